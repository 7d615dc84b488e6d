"""A non-editable install is whole: the wheel holds the shipped demonstrations (package data of mairl_jax.data)
and the UR5 model, and installed elsewhere it finds them from any working directory."""
import os
import subprocess
import sys
import zipfile

from conftest import ROOT


def test_wheel_installed_elsewhere_finds_the_shipped_demos(tmp_path):
    wheels, target, cwd = tmp_path / "wheels", tmp_path / "site", tmp_path / "elsewhere"
    cwd.mkdir()
    pip = [sys.executable, "-m", "pip", "-q", "--disable-pip-version-check"]
    built = subprocess.run([*pip, "wheel", "--no-deps", "-w", str(wheels), str(ROOT)], capture_output=True,
                           text=True, timeout=600)
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = wheels.glob("mairl_jax-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for member in ("mairl_jax/data/experts/halfcheetah.npz", "mairl_jax/data/experts/ant_meta.json",
                   "envs/assets/ur5.xml", "mairl_jax/sweep/__main__.py", "mairl_jax/data/__main__.py"):
        assert member in names, member
    installed = subprocess.run([*pip, "install", "--no-deps", "--target", str(target), str(wheel)],
                               capture_output=True, text=True, timeout=600)
    assert installed.returncode == 0, installed.stderr[-2000:]
    code = ("import mairl_jax; from mairl_jax.run import inputs; from mairl_jax import data; "
            "d = data.load(inputs.EXPERTS_DIR / 'halfcheetah.npz', obs_dim=17, act_dim=6, env='halfcheetah'); "
            "print(mairl_jax.__file__, inputs.EXPERTS_DIR, d.num_episodes)")
    env = dict(os.environ, PYTHONPATH=str(target), JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    package, experts, episodes = out.stdout.split()
    assert package.startswith(str(target)) and experts.startswith(str(target)) and int(episodes) > 0, out.stdout
