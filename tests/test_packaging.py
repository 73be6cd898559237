"""pyproject.toml ships every data file of calibration/ without setuptools' "would be ignored"
warnings: each data folder is a listed package with patterns that match its files; and `make`
installs the package quietly."""

import fnmatch
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_calibration_data_file_is_declared_in_its_own_package():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packages, data = set(cfg["packages"]), cfg["package-data"]
    for folder in [ROOT / "calibration", *sorted(p for p in (ROOT / "calibration").iterdir() if p.is_dir()
                                              and p.name != "__pycache__")]:
        name = ".".join(["toolpuppet", *folder.relative_to(ROOT).parts])
        assert name in packages, f"{folder} is not in [tool.setuptools] packages (setuptools warns, and may drop it)"
        for f in folder.iterdir():
            if f.is_file() and f.suffix != ".py":
                assert any(fnmatch.fnmatch(f.name, pat) for pat in data.get(name, [])), \
                    f"{f.relative_to(ROOT)} matches no package-data pattern of {name}"


def test_make_installs_editable_without_the_setuptools_notice_and_hides_no_other_warning(tmp_path):
    """`make`'s editable install, its own command line (into a scratch prefix, not this venv), prints
    nothing: not setuptools' "Editable installation" notice, which pip shows even with --quiet; and
    the warning filter it runs under hides that notice alone."""
    make = shutil.which("make")
    if make is None:
        pytest.skip("no make")
    venv = Path(sys.prefix)
    plan = subprocess.run([make, "-n", "-B", f"VENV={venv}", f"{venv}/.installed"], cwd=ROOT,
                          capture_output=True, text=True, check=True).stdout.splitlines()
    install = next(line for line in plan if " install --quiet -e ." in line)
    # --ignore-installed: pip would otherwise uninstall this venv's own toolpuppet first
    r = subprocess.run(f"{install} --no-deps --ignore-installed --prefix {tmp_path}", shell=True, cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert (r.stdout + r.stderr).strip() == "", r.stdout + r.stderr
    assert subprocess.run([sys.executable, "-c", "import toolpuppet.app.cli"]).returncode == 0    # still installed
    env = install[:install.index(f" {venv}/bin/python")]        # the VAR=value words before pip
    warn = "import warnings; warnings.warn('Editable installation. (the notice)'); warnings.warn('a real one')"
    r = subprocess.run(f'{env} {sys.executable} -c "{warn}"', shell=True, capture_output=True, text=True)
    assert "a real one" in r.stderr and "the notice" not in r.stderr, r.stderr
