"""pyproject.toml ships every data file of calibration/ without setuptools' "would be ignored"
warnings: each data folder is a listed package with patterns that match its files."""

import fnmatch
import tomllib
from pathlib import Path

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
