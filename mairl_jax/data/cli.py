"""The demonstration command line: `python -m mairl_jax.data inspect FILE [--env NAME]` prints `summary()` as one
line of JSON (exit 0), or one line `error: <message>` on stderr (exit 2); `python -m mairl_jax.data import ...`
converts imitation / Minari datasets (`mairl_jax.data.importers`)."""
from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from mairl_jax.data.demos import load, summary
from mairl_jax.data.format import DemoError



def _parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m mairl_jax.data", description="Expert demonstration files.")
    commands = parser.add_subparsers(dest="command", required=True)
    inspect = commands.add_parser("inspect", help="validate a file and print its summary as one line of JSON")
    inspect.add_argument("file", help="demonstration .npz file")
    inspect.add_argument("--env", default=None, help="registered env the file must match (name, obs/act dims)")
    return parser.parse_args(argv)


def _expected_for_env(name: str) -> dict:
    """load() keyword arguments that pin the file to registered env `name`; DemoError if it cannot be built."""
    try:
        from envs import registry  # lazy: only --env needs it, and env modules may pull in heavy dependencies

        spec = registry.make(name).spec
    except Exception as exc:  # unknown name, missing optional dependency, ...: all one line for the user
        raise DemoError(" ".join(f"--env '{name}': {exc}".splitlines())) from None
    return {"obs_dim": spec.obs_dim, "act_dim": spec.act_dim, "env": name, "discrete": spec.discrete}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 invalid file or env)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["import"]:  # imitation / Minari converters: mairl_jax.data.importers (its own --help)
        from mairl_jax.data.importers import main as import_main
        return import_main(argv[1:])
    args = _parse_args(argv)
    try:
        expected = _expected_for_env(args.env) if args.env is not None else {}
        demos = load(args.file, **expected)
    except DemoError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(summary(demos), allow_nan=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
