"""Build an FMU (FMI 2.0 or FMI 3.0) from a variable table and its C files with gcc.

A plant folder holds ``model.toml`` (the variable table, :mod:`plants.variables`) and the C
file(s) it lists (equations only, against ``plants/fmi/fmu_model.h``); a plant FMU offers Model
Exchange and Co-Simulation. A sampled model's table (a controller, built by
``experiments.export``) gives a Co-Simulation FMU. The FMI glue in ``plants/fmi/`` (the core,
one kind file, the FMI-version file) is shared by every model; the FMI headers come from the installed fmpy
package (``fmpy/c-code``), so no foreign file lives in this tree.

The FMU holds ``modelDescription.xml``, the linux64 / x86_64-linux binary and ``sources/``
(glue, model and generated files; for FMI 3 also ``buildDescription.xml``), so that
``fmpy compile`` rebuilds it on another platform.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import zipfile
from pathlib import Path

from plants import codegen
from plants.variables import ModelTable, load_table

PLANTS_DIR = Path(__file__).resolve().parent
GLUE_DIR = PLANTS_DIR / "fmi"
CARTPOLE_DIR = PLANTS_DIR / "cartpole"
GLUE_HEADERS = ("fmu_core.h", "fmu_model.h")
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared", "-fvisibility=hidden",
          "-Wall", "-Wextra", "-Werror", "-pedantic")
BINARY_DIRS = {2: "linux64", 3: "x86_64-linux"}
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)  # fixed timestamps: same inputs give the same FMU bytes


def fmi_header_dir() -> Path:
    """``fmpy/c-code`` of the installed fmpy: the FMI 2 and 3 headers we compile against."""
    import fmpy

    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file() or not (path / "fmi3Functions.h").is_file():
        raise FileNotFoundError(f"FMI headers not found in {path}; reinstall fmpy")
    return path


def write_sources(table: ModelTable, fmi_version: int, sources_dir: Path) -> list[Path]:
    """Write glue, model and generated files into ``sources_dir``; returns the .c files."""
    sources_dir.mkdir(parents=True, exist_ok=True)
    for name in GLUE_HEADERS + codegen.glue_sources(table, fmi_version):
        shutil.copyfile(GLUE_DIR / name, sources_dir / name)
    for path in table.source_paths():
        shutil.copyfile(path, sources_dir / path.name)
    for extra in sorted(table.folder.glob("*.h")):
        shutil.copyfile(extra, sources_dir / extra.name)
    (sources_dir / "model_variables.h").write_text(codegen.c_header(table), encoding="utf-8")
    (sources_dir / "model_variables.c").write_text(codegen.c_source(table), encoding="utf-8")
    if fmi_version == 3:
        (sources_dir / "buildDescription.xml").write_text(codegen.build_description(table), encoding="utf-8")
    return [sources_dir / name for name in codegen.c_files(table, fmi_version)]


def compile_binary(c_files: list[Path], include_dirs: list[Path], output: Path, cc: str = "gcc") -> None:
    """Compile ``c_files`` into the shared library ``output`` with warnings as errors.

    Raises
    ------
    RuntimeError
        with the compiler's output when compilation fails.
    """
    output.parent.mkdir(parents=True, exist_ok=True)
    command = [cc, *CFLAGS, *(f"-I{d}" for d in include_dirs), *map(str, c_files), "-o", str(output), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"compiling {output.name} failed:\n{' '.join(command)}\n{result.stderr}")


def _zip_dir(folder: Path, target: Path) -> None:
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as zf:
        for path in sorted(p for p in folder.rglob("*") if p.is_file()):
            info = zipfile.ZipInfo(path.relative_to(folder).as_posix(), date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, path.read_bytes())
    os.replace(tmp, target)  # atomic: a concurrent reader never sees half an FMU


def build_fmu(plant_dir: str | Path, out_dir: str | Path, fmi_version: int = 2,
              fmu_name: str | None = None, cc: str = "gcc") -> Path:
    """Build the FMU of the plant in ``plant_dir`` into ``out_dir``.

    Parameters
    ----------
    plant_dir : folder with ``model.toml`` and the C sources it lists
    out_dir : where the FMU is written (created if missing)
    fmi_version : 2 (FMI 2.0, Model Exchange + Co-Simulation) or 3 (FMI 3.0, both interfaces)
    fmu_name : file name without ``.fmu``; default ``<identifier>`` for FMI 2 and
        ``<identifier>-fmi3`` for FMI 3
    cc : C compiler (gcc-compatible flags)

    Returns
    -------
    Path of the written ``.fmu``.
    """
    return build_model(load_table(Path(plant_dir) / "model.toml"), out_dir, fmi_version, fmu_name, cc)


def build_model(table: ModelTable, out_dir: str | Path, fmi_version: int = 2,
                fmu_name: str | None = None, cc: str = "gcc") -> Path:
    """Build the FMU of a variable table (a plant's model.toml, or a controller's table made by
    :func:`plants.variables.make_table`) into ``out_dir``; arguments as :func:`build_fmu`."""
    if fmi_version not in BINARY_DIRS:
        raise ValueError(f"fmi_version must be 2 or 3, got {fmi_version!r}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    name = fmu_name or (table.identifier if fmi_version == 2 else f"{table.identifier}-fmi3")
    with tempfile.TemporaryDirectory(prefix=f"{name}-", dir=out_dir) as tmp:
        root = Path(tmp)
        (root / "modelDescription.xml").write_text(codegen.model_description(table, fmi_version), encoding="utf-8")
        sources = root / "sources"
        c_files = write_sources(table, fmi_version, sources)
        binary = root / "binaries" / BINARY_DIRS[fmi_version] / f"{table.identifier}.so"
        compile_binary(c_files, [sources, fmi_header_dir()], binary, cc=cc)
        target = out_dir / f"{name}.fmu"
        _zip_dir(root, target)
    return target


def build_cartpole(out_dir: str | Path) -> tuple[Path, Path]:
    """Build ``CartPole.fmu`` (FMI 2.0) and ``CartPole-fmi3.fmu`` (FMI 3.0) into ``out_dir``."""
    return build_fmu(CARTPOLE_DIR, out_dir, 2), build_fmu(CARTPOLE_DIR, out_dir, 3)


def inputs_of(plant_dir: str | Path) -> list[Path]:
    """Every file an FMU of ``plant_dir`` is built from (to decide whether it is stale)."""
    plant_dir = Path(plant_dir)
    files = [p for p in plant_dir.iterdir() if p.suffix in {".toml", ".c", ".h"}]
    files += [p for p in GLUE_DIR.iterdir() if p.suffix in {".c", ".h"}]
    files += [PLANTS_DIR / "build.py", PLANTS_DIR / "codegen.py", PLANTS_DIR / "variables.py"]
    return files


def is_stale(fmu: str | Path, plant_dir: str | Path) -> bool:
    """True if ``fmu`` is missing or older than any file it is built from."""
    fmu = Path(fmu)
    if not fmu.is_file():
        return True
    built = fmu.stat().st_mtime
    return any(p.stat().st_mtime > built for p in inputs_of(plant_dir))
