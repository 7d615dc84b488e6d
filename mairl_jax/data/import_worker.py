"""The decoding half of `mairl_jax.data.importers`, run in a child process so that a reader library that crashes
(pyarrow and HDF5 segfault on some damaged files) or raises anything at all costs one error line, not the process.

    python -m mairl_jax.data.import_worker KIND SRC RESULT.npz ERROR.txt

KIND is imitation | minari. Exit 0: RESULT.npz (written atomically, plain arrays, no pickles) holds
    meta                 0-d str: JSON {"env_id": str | null, "dataset_id": str | null, "format": str}
    episodes             int scalar E
    <i>/obs              [L+1, do] numeric (as stored)
    <i>/act              [L] or [L, da] numeric
    <i>/rew              [L] numeric (absent where the source has no rewards)
    end                  int8 [E, 2]: imitation: (terminal, info_truncated); minari: (terminated, truncated) of the
                         last step; info_truncated is -1 where the infos do not say
Exit 2: ERROR.txt holds one line (the reason, naming the file that could not be read). Any other exit (a signal,
an interpreter crash) is reported by the parent. Only the standard library, numpy and the reader packages are
imported here (pyarrow for imitation's HuggingFace `datasets` directories, h5py for Minari), never jax.

Episodes are returned as stored; the parent applies our rules (data.checks) and the time-limit semantics.
"""
from __future__ import annotations

import json
import os
import sys
import zipfile
from pathlib import Path

import numpy as np


class ReadFailure(Exception):
    """A source that cannot be decoded; the message is one line naming the file."""


def _optional(module: str, source, what: str):
    """Import an optional reader package or fail with one line naming the source, the package and the extra."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise ReadFailure(f"{source}: {what} needs the '{module}' package, which is not installed "
                          f"(pip install 'mairl_jax[import]')") from None


def _numeric(where: str, arr) -> np.ndarray:
    """arr as a numpy array of a numeric/bool dtype (never an object array, which np.savez would pickle)."""
    arr = np.asarray(arr)
    if arr.dtype.kind not in "biuf":
        raise ReadFailure(f"{where}: expected numbers, found dtype {arr.dtype}")
    return arr


# --- imitation: HuggingFace datasets directory (arrow files) --------------------------------------------------------
def _arrow_files(source: Path) -> list[Path]:
    """The arrow shards of a `datasets.Dataset.save_to_disk` directory, in order (state.json, else data-*.arrow)."""
    if (source / "dataset_dict.json").is_file():
        raise ReadFailure(f"{source}: a DatasetDict (several splits); pass one split's directory")
    state = source / "state.json"
    if state.is_file():
        try:
            files = [source / f["filename"] for f in json.loads(state.read_text())["_data_files"]]
        except (ValueError, KeyError, TypeError, UnicodeDecodeError) as exc:
            raise ReadFailure(f"{state}: not a datasets state file ({type(exc).__name__})") from None
    else:
        files = sorted(source.glob("*.arrow"))
    if not files:
        raise ReadFailure(f"{source}: no .arrow files (not an imitation / HuggingFace datasets directory)")
    for f in files:
        if not f.is_file():
            raise ReadFailure(f"{f}: listed in state.json but missing")
    return files


def _read_arrow(path: Path):
    """One arrow shard as a validated pyarrow Table (datasets writes the IPC stream format; the file format is also
    read)."""
    pa = _optional("pyarrow", path.parent, "an imitation datasets directory")
    with open(path, "rb") as f:
        is_file_format = f.read(6) == b"ARROW1"
    with pa.memory_map(str(path)) as f:
        table = (pa.ipc.open_file(f) if is_file_format else pa.ipc.open_stream(f)).read_all()
    table.validate(full=True)  # offsets and lengths checked before any value is read (pyarrow trusts them)
    return table


def _row_array(where: str, value) -> np.ndarray:
    """One cell of a list / list<list> arrow column -> numpy [L] or [L, d] (ragged rows or nulls refused)."""
    import pyarrow as pa

    if not isinstance(value, pa.Array):
        value = value.values  # a ListScalar
    if value is None:
        raise ReadFailure(f"{where}: null")
    if value.null_count:
        raise ReadFailure(f"{where}: {value.null_count} null entries")
    if pa.types.is_list(value.type) or pa.types.is_large_list(value.type) or pa.types.is_fixed_size_list(value.type):
        lengths = value.value_lengths().to_numpy(zero_copy_only=False)
        flat = value.flatten()
        if flat.null_count:
            raise ReadFailure(f"{where}: {flat.null_count} null entries")
        if len(lengths) and (lengths != lengths[0]).any():
            raise ReadFailure(f"{where}: rows of different lengths {sorted(set(lengths.tolist()))[:4]}")
        width = int(lengths[0]) if len(lengths) else 0
        return _numeric(where, flat.to_numpy(zero_copy_only=False)).reshape(len(lengths), width)
    return _numeric(where, value.to_numpy(zero_copy_only=False))


def _info_truncated(info) -> int:
    """The "TimeLimit.truncated" flag of one jsonpickle-encoded info string (parsed as JSON, never decoded into
    objects): 1, 0, or -1 where it is not there."""
    try:
        value = json.loads(info) if isinstance(info, (str, bytes)) else info
    except (TypeError, ValueError):
        return -1
    if isinstance(value, dict) and "TimeLimit.truncated" in value:
        return int(bool(value["TimeLimit.truncated"]))
    return -1


def _imitation_dataset(source: Path) -> dict:
    """Trajectories of imitation's datasets directory: one row per trajectory (obs, acts, infos, terminal[, rews])."""
    pa = _optional("pyarrow", source, "an imitation datasets directory")
    tables = []
    for f in _arrow_files(source):
        try:
            tables.append(_read_arrow(f))
        except ReadFailure:
            raise
        except Exception as exc:  # whatever pyarrow raises for damaged bytes
            raise ReadFailure(f"{f}: {type(exc).__name__}: {exc} (a damaged or truncated file?)") from None
    table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
    missing = [k for k in ("obs", "acts", "terminal") if k not in table.column_names]
    if missing:
        raise ReadFailure(f"{source}: no column(s) {missing}; found {table.column_names}")
    cols = {k: table.column(k).combine_chunks() for k in ("obs", "acts", "terminal", "infos", "rews")
            if k in table.column_names}
    out = {"episodes": []}
    for i in range(table.num_rows):
        where = f"{source}: trajectory {i}"
        terminal = cols["terminal"][i].as_py()
        if not isinstance(terminal, bool):
            raise ReadFailure(f"{where}: 'terminal' is {terminal!r}, not a bool")
        info_trunc = -1
        if "infos" in cols and cols["infos"][i].is_valid:
            infos = cols["infos"][i].values
            info_trunc = _info_truncated(infos[len(infos) - 1].as_py()) if len(infos) else -1
        rew = _row_array(f"{where}, field 'rews'", cols["rews"][i]) if "rews" in cols and cols["rews"][i].is_valid else None
        out["episodes"].append({"obs": _row_array(f"{where}, field 'obs'", cols["obs"][i]),
                                "act": _row_array(f"{where}, field 'acts'", cols["acts"][i]),
                                "rew": rew, "end": (int(terminal), info_trunc)})
    out["meta"] = {"env_id": None, "dataset_id": None, "format": "imitation-datasets"}
    return out


# --- imitation: old npz ---------------------------------------------------------------------------------------------
def _imitation_npz(source: Path) -> dict:
    """Trajectories of imitation's old npz (keys obs, acts, terminal, indices[, rews]; infos are never read)."""
    if not zipfile.is_zipfile(source):
        raise ReadFailure(f"{source}: not an npz archive or a datasets directory (pickle files are refused)")
    with np.load(source, allow_pickle=False) as npz:
        missing = [k for k in ("obs", "acts", "terminal", "indices") if k not in npz.files]
        if missing:
            raise ReadFailure(f"{source}: imitation npz without key(s) {missing}; found {sorted(npz.files)}")
        try:
            obs, acts, terminal, idx = (npz[k] for k in ("obs", "acts", "terminal", "indices"))
            rews = npz["rews"] if "rews" in npz.files else None
        except ValueError as exc:  # an object array where a plain one belongs
            raise ReadFailure(f"{source}: {' '.join(str(exc).split())}") from None
    obs, acts = _numeric(f"{source}: 'obs'", obs), _numeric(f"{source}: 'acts'", acts)
    idx = _numeric(f"{source}: 'indices'", idx).astype(np.int64)
    if idx.ndim != 1 or (np.diff(idx) < 0).any() or (len(idx) and (idx[0] < 0 or idx[-1] > len(acts))):
        raise ReadFailure(f"{source}: 'indices' are not sorted split points within the {len(acts)} actions")
    obs_parts = np.split(obs, idx + np.arange(len(idx)) + 1)
    act_parts = np.split(acts, idx)
    rew_parts = np.split(_numeric(f"{source}: 'rews'", rews), idx) if rews is not None else [None] * len(act_parts)
    terminal = np.asarray(terminal).reshape(-1)
    if not len(obs_parts) == len(act_parts) == len(terminal):
        raise ReadFailure(f"{source}: {len(act_parts)} trajectories by 'indices' but {len(terminal)} 'terminal' flags")
    episodes = [{"obs": o, "act": a, "rew": r, "end": (int(bool(t)), -1)}
                for o, a, t, r in zip(obs_parts, act_parts, terminal, rew_parts)]
    return {"episodes": episodes, "meta": {"env_id": None, "dataset_id": None, "format": "imitation-npz"}}


def read_imitation(source: str) -> dict:
    """imitation trajectories at `source` (datasets directory or old npz) -> {"episodes": [...], "meta": {...}}."""
    p = Path(source)
    return _imitation_dataset(p) if p.is_dir() else _imitation_npz(p)


# --- Minari ---------------------------------------------------------------------------------------------------------
def minari_file(source: str) -> Path:
    """The main_data.hdf5 of a Minari dataset directory (or the file itself)."""
    p = Path(source)
    for candidate in (p, p / "data" / "main_data.hdf5", p / "main_data.hdf5"):
        if candidate.is_file():
            return candidate
    if p.is_dir() and (any(p.glob("**/*.arrow")) or any(p.glob("data/episode_*"))):
        raise ReadFailure(f"{source}: a Minari dataset in the arrow format; only the HDF5 format is supported")
    raise ReadFailure(f"{source}: no Minari main_data.hdf5 there")


def _env_id(env_spec) -> str | None:
    """The gymnasium id in a Minari `env_spec` (a JSON string of gymnasium's EnvSpec), or None."""
    if isinstance(env_spec, bytes):
        env_spec = env_spec.decode("utf-8", errors="replace")
    if not isinstance(env_spec, str):
        return None
    try:
        spec = json.loads(env_spec)
    except ValueError:
        return None
    return str(spec["id"]) if isinstance(spec, dict) and spec.get("id") else None


def _minari_meta(path: Path, attrs) -> dict:
    """Env id and dataset id from metadata.json beside the file (Minari >= 0.5) or the file's attrs (0.4)."""
    meta = {}
    for candidate in (path.parent / "metadata.json", path.parent.parent / "metadata.json"):
        if candidate.is_file():
            try:
                meta = json.loads(candidate.read_text())
            except (ValueError, UnicodeDecodeError) as exc:
                raise ReadFailure(f"{candidate}: not JSON ({type(exc).__name__})") from None
            break
    if not isinstance(meta, dict):
        raise ReadFailure(f"{path.parent / 'metadata.json'}: not a JSON object")
    env_spec = meta.get("env_spec", attrs.get("env_spec"))
    dataset_id = meta.get("dataset_id", attrs.get("dataset_id"))
    if isinstance(dataset_id, bytes):
        dataset_id = dataset_id.decode("utf-8", errors="replace")
    return {"env_id": _env_id(env_spec), "dataset_id": str(dataset_id) if dataset_id is not None else None,
            "format": "minari-hdf5"}


def _episode_number(name: str, path: Path) -> int:
    try:
        return int(name.split("_", 1)[1])
    except ValueError:
        raise ReadFailure(f"{path}: group '{name}' is not episode_<number>") from None


def read_minari(source: str) -> dict:
    """Minari HDF5 episodes (episode-id order) -> {"episodes": [...], "meta": {...}}; flat Box spaces only."""
    path = minari_file(source)
    h5py = _optional("h5py", path, "a Minari HDF5 dataset")
    episodes = []
    with h5py.File(path, "r") as f:
        names = sorted((k for k in f.keys() if k.startswith("episode_")), key=lambda k: _episode_number(k, path))
        if not names:
            raise ReadFailure(f"{path}: no episode_<i> groups")
        meta = _minari_meta(path, dict(f.attrs))
        for name in names:
            g = f[name]
            for key in ("observations", "actions", "rewards", "terminations", "truncations"):
                if key not in g:
                    raise ReadFailure(f"{path}: {name} has no '{key}'")
                if not isinstance(g[key], h5py.Dataset):
                    raise ReadFailure(f"{path}: {name}/{key} is a group (Dict/Tuple space); only flat Box spaces")
            read = lambda key: _numeric(f"{path}: {name}/{key}", g[key][()])
            term, trunc = read("terminations").reshape(-1), read("truncations").reshape(-1)
            if len(term) != len(trunc) or not len(term):
                raise ReadFailure(f"{path}: {name}: {len(term)} terminations but {len(trunc)} truncations")
            early = np.flatnonzero((term[:-1] != 0) | (trunc[:-1] != 0))
            if early.size:
                raise ReadFailure(f"{path}: {name}: episode ends at step {int(early[0])} of {len(term)} "
                                  "(terminated or truncated before its last step)")
            episodes.append({"obs": read("observations"), "act": read("actions"), "rew": read("rewards"),
                             "end": (int(term[-1] != 0), int(trunc[-1] != 0))})
    return {"episodes": episodes, "meta": meta}


# --- protocol -------------------------------------------------------------------------------------------------------
READERS = {"imitation": read_imitation, "minari": read_minari}


def write_result(path: str, decoded: dict) -> None:
    """Write decoded episodes as the RESULT.npz described above (tmp file, then rename)."""
    arrays = {"meta": np.array(json.dumps(decoded["meta"]), dtype=np.str_),
              "episodes": np.array(len(decoded["episodes"]), dtype=np.int64),
              "end": np.array([e["end"] for e in decoded["episodes"]], dtype=np.int8).reshape(-1, 2)}
    for i, e in enumerate(decoded["episodes"]):
        arrays[f"{i}/obs"], arrays[f"{i}/act"] = e["obs"], e["act"]
        if e["rew"] is not None:
            arrays[f"{i}/rew"] = e["rew"]
    tmp = path + ".part"
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
    os.replace(tmp, path)


def _limit_memory(source: str) -> None:
    """Cap the address space (8 GiB or 32x the source size) so that a damaged length field makes the reader fail
    with MemoryError instead of swapping the machine to death."""
    try:
        import resource

        size = sum(p.stat().st_size for p in Path(source).rglob("*") if p.is_file()) if os.path.isdir(source) \
            else os.path.getsize(source)
        limit = max(8 << 30, 32 * size)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    except (ImportError, OSError, ValueError):
        pass


def main(argv: list[str]) -> int:
    """KIND SRC RESULT ERROR -> exit 0 (RESULT written) or 2 (one line in ERROR)."""
    kind, source, result, error = argv
    try:
        _limit_memory(source)
        write_result(result, READERS[kind](source))
        return 0
    except ReadFailure as exc:
        message = str(exc)
    except MemoryError:
        message = f"{source}: the reader ran out of memory (a damaged size field?)"
    except Exception as exc:  # anything a reader library raises for damaged bytes
        message = f"{source}: {type(exc).__name__}: {exc} (a damaged or truncated file?)"
    with open(error, "w") as f:
        f.write(" ".join(message.split()))
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
