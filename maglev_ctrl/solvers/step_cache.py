"""A model structure's compiled Newmark step, found again from the structure alone.

Building a structure's step in a process costs 0.1-0.3 s before the compiled library can
be looked up: the plant's collocation in SX, its Jacobians and the Schur elimination, the
solver check (:meth:`~maglev_ctrl.solvers.newmark.NewmarkIntegrator.elimination_growth`,
a trim and three Newton matrices), then the generated C source whose hash names the library
(:func:`~maglev_ctrl.solvers.codegen.compiled`). A study's sweep workers each did that for
each of its seven structures.

Once a structure's step is compiled, its **record** (a small JSON file in the compile
cache) keeps what a later process needs to run it: the library's file, the Newton
iterations' linear solver and the run-constants Function (``B D^-1``, ``D^-1`` of the
elimination, serialised by CasADi: exact). The record's name is a hash of the structure
(:func:`~maglev_ctrl.physics.structure.structural_key`), the source of ``physics/`` and
``solvers/`` (any change to the model or the step voids every record), the CasADi version
and the C compiler, so a record is only found by a process that would generate the same
library. A record whose library is gone, or that does not fit the step it is loaded for, is
ignored and the step is built as without it. The study's compile-ahead child
(:mod:`~maglev_ctrl.studies.prebuild`) uses the records as its markers.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import casadi as ca

from . import codegen

__all__ = ["StepRecord", "record_path", "load", "save", "source_hash"]


@functools.cache
def source_hash() -> str:
    """sha256 of the CasADi version and of the model's and the solvers' source."""
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256(ca.__version__.encode())
    for path in sorted([*root.glob("physics/*.py"), *root.glob("solvers/*.py")]):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def record_path(params) -> Path:
    """The record's file for ``params``' structure (module docstring)."""
    from ..physics.structure import structural_key

    text = "\n".join([structural_key(params), source_hash(), str(codegen.compiler())])
    return codegen.cache_dir() / f"newmark_{hashlib.sha256(text.encode()).hexdigest()[:24]}.json"


@dataclass(frozen=True)
class StepRecord:
    """What a process needs to run a structure's compiled step: the library (``step``, an
    external Function, loaded from ``library``), the Newton solver ("lu" or "qr") and the
    run constants' Function."""

    step: ca.Function
    linear_solver: str
    constants: ca.Function
    library: Path


def load(params) -> StepRecord | None:
    """The record of ``params``' structure, or None (none yet, compilation off, its library
    gone, or unreadable)."""
    if not codegen.enabled():
        return None
    try:
        data = json.loads(record_path(params).read_text())
        lib = codegen.cache_dir() / data["library"]
        if not lib.is_file():
            return None
        constants = ca.Function.deserialize(data["constants"])
        return StepRecord(codegen.load_library(data["name"], lib), data["linear_solver"],
                          constants, lib)
    except (OSError, ValueError, KeyError, TypeError, RuntimeError):
        return None


def save(params, step: ca.Function, library: Path, linear_solver: str,
         constants: ca.Function) -> None:
    """Write the record of ``params``' structure (atomically; nothing if the cache cannot be
    written: the next process builds the step as before)."""
    path = record_path(params)
    text = json.dumps(dict(name=step.name(), library=Path(library).name,
                           linear_solver=linear_solver, constants=constants.serialize()))
    part = path.parent / f".{path.name}.{os.getpid()}.tmp"
    try:
        part.write_text(text)
        os.replace(part, path)
    except OSError:
        part.unlink(missing_ok=True)
