"""A real install: the wheel carries the built-in topologies and launch configs and runs outside the checkout.

The wheel is built offline (``--no-build-isolation``, with the setuptools that the
``test`` extra installs) from a copy of the sources, installed with ``--no-deps``
into a fresh venv in a temp folder, and given its dependencies without
reinstalling torch: a ``.pth`` file appends this interpreter's site-packages.
Python adds a directory named in a ``.pth`` file to ``sys.path`` but does not
process the ``.pth`` files inside it, so the checkout's editable ``dfl`` stays
out of reach and ``import dfl`` finds the wheel's (each test checks which).
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from conftest import REPO, SQUARE

pytestmark = pytest.mark.slow

#: What the wheel is built from; copied, because pip builds in the source tree and would leave
#: build/ and egg-info behind in the checkout.
SOURCES = ("pyproject.toml", "README.md", "src", "topologies", "launch")
BUILTIN = {"topologies": "*.gml", "launch": "*.yaml"}


def run(cmd: list, cwd: Path, timeout: float = 120, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``cmd`` outside the checkout and insist that it succeeds."""
    full_env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    proc = subprocess.run([str(c) for c in cmd], cwd=cwd, capture_output=True, text=True, timeout=timeout,
                          env={**full_env, **(env or {})})
    assert proc.returncode == 0, f"{' '.join(map(str, cmd))} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    return proc


def build_backend_problem() -> str | None:
    """Why an offline build cannot run here, or None."""
    try:
        import setuptools
    except ImportError:
        return "setuptools is not installed"
    major = int(setuptools.__version__.split(".")[0])
    return None if major >= 77 else f"setuptools {setuptools.__version__} is older than pyproject's setuptools>=77"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    problem = build_backend_problem()
    assert problem is None, f"{problem}: the offline wheel build needs it in this venv (the test extra installs it)"
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src-copy"
    src.mkdir()
    # *.so: the editable install's in-place build of dfl._xxh3; the wheel must compile its own
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build", "*.so")
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=ignore)
        else:
            shutil.copy2(REPO / name, src / name)
    out = tmp / "dist"
    run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q", src,
         "-w", out], cwd=tmp)
    (found,) = out.glob("dfl-*.whl")
    return found


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed and this interpreter's packages (torch, ...) on its path."""
    root = tmp_path_factory.mktemp("venv") / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", root], cwd=root.parent)
    python = root / "bin" / "python"
    # pip from this venv installs into the fresh one (--python), which has no pip of its own; before the .pth
    # below exists, so that pip sees no dfl already installed and touches nothing outside the fresh venv.
    run([sys.executable, "-m", "pip", "--python", python, "install", "--no-deps", "--no-index", "-q", wheel],
        cwd=root.parent)
    site = Path(run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                    cwd=root.parent).stdout.strip())
    # this interpreter's site-packages folders (and those its own .pth files added), never a source folder
    ours = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"],
                          *(p for p in sys.path if Path(p).name in ("site-packages", "dist-packages"))])
    (site / "_dfl_test_deps.pth").write_text("".join(f"{p}\n" for p in ours if Path(p).is_dir()))
    return root


@pytest.fixture()
def away(tmp_path) -> Path:
    """A working folder outside the checkout."""
    assert REPO not in tmp_path.resolve().parents
    return tmp_path


def test_wheel_holds_every_module_and_the_builtin_files(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {p.relative_to(REPO / "src").as_posix() for p in (REPO / "src" / "dfl").rglob("*.py")
               if "__pycache__" not in p.parts}
    missing = sorted(modules - names)
    assert not missing, f"not in the wheel (add the package to [tool.setuptools] packages): {missing}"
    for folder, pattern in BUILTIN.items():
        files = sorted(p.name for p in (REPO / folder).glob(pattern))
        assert files and all(f"dfl/{folder}/{f}" in names for f in files), (folder, files)


def test_wheel_carries_the_compiled_receive_check(wheel, venv, away):
    names = zipfile.ZipFile(wheel).namelist()
    assert any(n.startswith("dfl/_xxh3") and n.endswith(".so") for n in names), names
    code = "import dfl.flat as f; print(f.KERNEL.__file__, f.KERNEL.isa())"
    where, isa = run([venv / "bin" / "python", "-c", code], cwd=away).stdout.split()
    assert venv in Path(where).parents and isa in ("avx2", "scalar")


def test_installed_dfl_is_the_wheel(venv, away):
    code = ("import json, dfl, dfl.assets, dfl.topology, dfl.bench.common as c; print(json.dumps(["
            "dfl.__file__, str(dfl.topology.resolve_path('gaia')), str(c.BASE_CONFIG), "
            "str(dfl.assets.path('launch', 'real.yaml')), dfl.topology.load('nws').num_silos]))")
    module, gaia, demo, real, nws = json.loads(run([venv / "bin" / "python", "-c", code], cwd=away).stdout)
    for path in (module, gaia, demo, real):
        assert Path(path).is_file() and venv in Path(path).parents, path
    assert nws == 22
    assert "usage" in run([venv / "bin" / "dfl", "--help"], cwd=away).stdout


def test_overlay_on_gaia_from_the_wheel(venv, away):
    out = run([venv / "bin" / "python", "-m", "dfl.overlay", "--topology", "gaia"], cwd=away).stdout
    assert "gaia (11 silos)" in out
    assert any(line.startswith("| ring | 11 |") for line in out.splitlines()), out


def test_four_silo_federation_from_the_wheel(venv, away):
    topo = shutil.copy(SQUARE, away / "square.gml")
    cfg = {"topology": {"name": str(topo), "overlay": "ring"}, "links": {"mode": "none"}, "model": {"name": "dronet"},
           "data": {"format": "synth", "root": str(away / "synth"), "input_size": 32, "synth_frames": 48,
                    "synth_test_frames": 32},
           "train": {"rounds": 4}, "eval": {"every": 2}, "checkpoint": {"every": 0},
           "output": {"dir": str(away / "run"), "log_every": 0}}
    (away / "tiny.yaml").write_text(json.dumps(cfg))  # JSON is YAML
    run([venv / "bin" / "python", "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "4",
         "-m", "dfl.silo", "--config", away / "tiny.yaml"], cwd=away, timeout=300,
        env={"OMP_NUM_THREADS": "1", "GLOO_SOCKET_IFNAME": "lo"})
    summary = json.loads((away / "run" / "summary.json").read_text())
    assert summary["num_silos"] == 4 and math.isfinite(summary["rmse"])
