"""Everything the toolkit writes goes through here: atomic files and folders, JSON, NetCDF.

A result file is written to a temporary file in its own folder and renamed into place, so
a reader (or a resumed sweep) never sees half a file; a report folder is built in a
temporary sibling folder and its files moved in at the end (:func:`atomic_folder`).
Output folders are checked before any work is done (:func:`check_output_folder`).

Errors are :class:`~maglev_ctrl.errors.MaglevError` / ``ParameterError`` with one line
naming the path (and, for a checked folder, the argument it came from).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import tempfile
from pathlib import Path

from .errors import MaglevError, ParameterError

__all__ = ["atomic_write", "write_text", "write_json", "write_netcdf", "warm_netcdf_writer",
           "json_clean", "atomic_folder", "check_output_folder", "check_output_file"]


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp_path)`` on a temporary file next to ``path``, then rename it to
    ``path`` (no half files). The file gets the umask's ordinary mode."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        os.close(fd)
    except OSError as exc:
        raise MaglevError(f"cannot write '{path}': {exc.strerror or exc}") from None
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)       # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except OSError as exc:
        raise MaglevError(f"cannot write '{path}': {exc.strerror or exc}") from None
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text(path: Path, text: str) -> None:
    """A text file, atomically."""
    atomic_write(Path(path), lambda tmp: Path(tmp).write_text(text))


def json_clean(x):
    """JSON-safe copy: numpy scalars and arrays to Python, non-finite floats to None,
    dataclasses with a ``to_json`` method through it."""
    import numpy as np

    if hasattr(x, "to_json") and not isinstance(x, type):
        return json_clean(x.to_json())
    if isinstance(x, dict):
        return {k: json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_clean(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_json(path: Path, data) -> None:
    """JSON (non-finite numbers as null), indented, atomically."""
    write_text(path, json.dumps(json_clean(data), indent=2) + "\n")


def warm_netcdf_writer() -> None:
    """Start importing what :func:`write_netcdf` needs, once, in a thread (it writes an
    empty Dataset to memory): xarray's writer asks Dask for its scheduler when Dask is
    installed, which imports ``distributed`` (0.2-0.6 s). A sweep calls this while its
    workers run, so that writing its results does not pay it after the last run; the
    thread takes no results from the workers (this process's main thread saves them as
    they come), and :func:`write_netcdf` waits for it."""
    global _warming
    if _warming is None:
        import threading

        _warming = threading.Thread(target=_write_empty, name="maglev-netcdf-warm",
                                    daemon=True)
        _warming.start()


def _write_empty() -> None:
    import xarray as xr

    try:
        xr.Dataset().to_netcdf(engine="scipy")
    except Exception:  # noqa: BLE001 - only a warm-up: write_netcdf reports its own errors
        pass


_warming = None


def write_netcdf(path: Path, ds) -> None:
    """An xarray Dataset as NetCDF3 through scipy (no extra dependency), atomically; units
    are in the variables' attributes."""
    if _warming is not None:
        _warming.join()
    atomic_write(Path(path), lambda tmp: ds.to_netcdf(tmp, engine="scipy"))


@contextlib.contextmanager
def atomic_folder(out: Path):
    """``with atomic_folder(out) as tmp:`` write files into ``tmp``; on success they are
    moved into ``out`` (created if needed), on failure nothing of them reaches ``out``."""
    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    except OSError as exc:
        raise MaglevError(f"cannot write '{out}': {exc.strerror or exc}") from None
    try:
        yield tmp
        out.mkdir(parents=True, exist_ok=True)
        for f in tmp.iterdir():
            f.replace(out / f.name)
    except OSError as exc:
        raise MaglevError(f"cannot write '{out}': {exc.strerror or exc}") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _probe(folder: Path, value, name: str) -> None:
    """Create and remove a temporary file in ``folder``: ParameterError naming ``name`` if
    that is refused (read-only, no permission, a pseudo file system)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".maglev-ctrl-probe.")
        os.close(fd)
        os.unlink(tmp)
    except OSError as exc:
        where = "" if str(folder) == str(value) else f" ('{folder}')"
        raise ParameterError(f"{name} = '{value}' cannot be written{where}: "
                             f"{exc.strerror or exc}", argument=name) from None


def _nearest_existing(path: Path, value, name: str) -> Path:
    """The folder itself or its nearest existing ancestor (refused when that is a file)."""
    for folder in (path, *path.parents):
        if folder.exists():
            if not folder.is_dir():
                raise ParameterError(f"{name} = '{value}': '{folder}' is not a folder",
                                     argument=name)
            return folder
    return Path(".")


def _check_name(value, name: str) -> None:
    """A path the operating system can take: no NUL character (ParameterError)."""
    if "\x00" in str(value):
        raise ParameterError(f"{name} = {str(value)!r}: a path cannot contain a NUL character",
                             argument=name)


def check_output_folder(value, name: str = "out") -> Path:
    """An output folder checked before any work is done: an empty name, an existing file,
    a path below a file, and a folder that cannot be created or written (probed with a
    temporary file in it, or in its nearest existing ancestor) are refused
    (ParameterError naming ``name``). Nothing is left behind."""
    if value is None or not str(value).strip():
        raise ParameterError(f"{name} = {str(value or '')!r}: give an output folder (an empty "
                             "name would write into the current folder)", argument=name)
    _check_name(value, name)
    out = Path(value)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"{name} = '{value}' exists and is not a folder", argument=name)
    _probe(_nearest_existing(out, value, name), value, name)
    return out


def check_output_file(value, name: str) -> Path:
    """An output file (``--write-params FILE``) checked before any work: not empty, not a
    folder, and its folder can be created and written (ParameterError naming ``name``)."""
    if value is None or not str(value).strip():
        raise ParameterError(f"{name} = {str(value or '')!r}: give a file name", argument=name)
    _check_name(value, name)
    path = Path(value)
    if path.is_dir() or str(value).endswith(("/", os.sep)):
        raise ParameterError(f"{name} = '{value}' is a folder: give a file name", argument=name)
    _probe(_nearest_existing(path.parent, value, name), value, name)
    return path
