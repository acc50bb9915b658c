"""The sweep's files: what a run's record holds, where it is saved, how saved runs are read
back, and the Dataset assembled from them.

This module owns the on-disk format of :mod:`maglev_ctrl.studies.sweep`:

* :data:`STATUS_CODES` and :data:`RESPONSES`, the statuses and response variables of a run
  (re-exported by :mod:`~maglev_ctrl.studies.sweep`, where they are documented for users);
* a run's *record* (:func:`blank_record`, :func:`mark_failed`), saved atomically as
  ``DIR/runs/v<speed>_<on|off>_s<seed>.json`` (:func:`run_file`, :func:`save_record`)
  the moment the run finishes;
* reading the saved records back when a sweep starts again (:func:`existing_runs`: a
  record of other parameters is refused, an unreadable file is computed again);
* ``DIR/params.toml`` (:func:`write_params`) and the ``sweep.nc`` Dataset (:func:`dataset`:
  dims speed_kmh x aero x seed, units in the variables' attributes).

It computes nothing and starts nothing (see :mod:`~maglev_ctrl.studies.sweep_exec`).
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import ContactError, ConvergenceError, EquilibriumError, MaglevError, ParameterError
from ..files import json_clean, write_json, write_text

__all__ = ["STATUS_CODES", "RESPONSES", "RUN_FILE_VERSION", "key", "run_file", "blank_record",
           "mark_failed", "clean", "save_record", "existing_runs", "write_params", "dataset"]

#: status of a run -> integer code stored in ``sweep.nc`` (``status`` variable)
STATUS_CODES = {"ok": 0, "ContactError": 1, "ConvergenceError": 2, "EquilibriumError": 3,
                "MaglevError": 4}

#: the response variables of a run: name -> (units, long name)
RESPONSES = {
    "a_v_max": ("m/s^2", "car-body acceleration a_v,max over the crossing, eq 15"),
    "a_mid_max_departure": ("m/s^2", "max |midspan acceleration| of the departure (last) girder"),
    "gap_min": ("m", "smallest levitation gap of any magnet"),
    "gap_max": ("m", "largest levitation gap of any magnet"),
    "t_a_mid_max": ("s", "time of a_mid_max_departure since the start (may be after the "
                    "vehicle has left the last girder)"),
    "iso2631_awz_rms_m_s2": ("m/s^2", "ISO 2631-1 W_k weighted r.m.s. of the car-body "
                             "vertical acceleration at its centre, over the run"),
    "sperling_wz": ("1", "Sperling ride index Wz (vertical) of the car-body acceleration at "
                    "its centre, over the run"),
    "voltage_peak_V": ("V", "max |coil voltage| over magnets and time"),
    "current_peak_A": ("A", "max |coil current| over magnets and time"),
    "power_peak_W": ("W", "max |coil voltage x current| over magnets and time"),
    "saturated_fraction": ("1", "fraction of the time steps with any magnet at its voltage "
                           "limit (magnet.voltage_limit_V)"),
    "a_mid_dominant_mode": ("1", "girder mode n with the largest midspan acceleration of the "
                            "departure girder (its modal decomposition)"),
}

#: format version written into every run file (2: the responses of RESPONSES since the
#: ride-comfort / actuator figures; a_mid_max_departure with the free vibration after exit)
RUN_FILE_VERSION = 2


def key(speed: float, aero: str, seed: int) -> tuple:
    """A run's place in the grid: ``(speed km/h rounded to 1e-9, "on" | "off", seed)``."""
    return (float(round(speed, 9)), aero, int(seed))


def run_file(runs: Path, run_key: tuple) -> Path:
    """The file a run's record is saved in: ``runs/v<speed>_<aero>_s<seed>.json``."""
    speed, aero, seed = run_key
    return runs / f"v{speed!r}_{aero}_s{seed}.json"


def blank_record(speed_kmh: float, aero: str, seed: int, params_hash: str, worker: str) -> dict:
    """The record of a run before it ran: status ``ok``, responses None, times in s.

    Parameters
    ----------
    speed_kmh : the run's speed, km/h
    aero : ``"on"`` or ``"off"``
    seed : its ``irregularity.seed``
    params_hash : the sweep's :func:`~maglev_ctrl.studies.sweep.params_hash`
    worker : ``"host:pid"`` of the process that runs it
    """
    from .._version import __version__

    return dict(speed_kmh=float(speed_kmh), aero=aero, seed=int(seed),
                status="ok", status_code=0, reason="", **{k: None for k in RESPONSES},
                steps=None, wall_time_s=None, model_build_s=0.0,
                params_hash=params_hash, version=RUN_FILE_VERSION,
                maglev_ctrl=__version__, worker=worker)


def mark_failed(record: dict, exc: MaglevError) -> None:
    """Set the record's status, status code and one-line reason from the run's error."""
    kind = next((k.__name__ for k in (ContactError, ConvergenceError, EquilibriumError)
                 if isinstance(exc, k)), "MaglevError")
    record["status"], record["status_code"] = kind, STATUS_CODES[kind]
    record["reason"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def clean(record: dict) -> dict:
    """The record as it reads back from its JSON file (non-finite numbers -> None)."""
    return json.loads(json.dumps(json_clean(record)))


def save_record(runs: Path, record: dict) -> tuple:
    """Save a finished run's (cleaned) record atomically in ``runs``; return its key."""
    run_key = key(record["speed_kmh"], record["aero"], record["seed"])
    write_json(run_file(runs, run_key), record)
    return run_key


def existing_runs(runs: Path, want_hash: str, out: Path) -> dict:
    """Saved records by key. Unreadable files are ignored (recomputed and overwritten), and
    so are files of another :data:`RUN_FILE_VERSION` or without every response of
    :data:`RESPONSES`; a file of another parameter set is refused (ParameterError about
    ``out``)."""
    found = {}
    if not runs.is_dir():
        return found
    for f in sorted(runs.glob("v*.json")):
        try:
            rec = json.loads(f.read_text())
            run_key = key(float(rec["speed_kmh"]), str(rec["aero"]), int(rec["seed"]))
            h = rec["params_hash"]
            rec["status_code"] = STATUS_CODES[rec["status"]]
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if h != want_hash:
            raise ParameterError(
                f"out = '{out}' holds runs of other parameters ({f.name}: parameter hash {h}, "
                f"this sweep {want_hash}): use another --out or delete '{runs}'", argument="out")
        if rec.get("version") != RUN_FILE_VERSION or any(k not in rec for k in RESPONSES):
            continue
        found[run_key] = rec
    return found


def write_params(out: Path, params) -> None:
    """``out/params.toml``: the sweep's parameters, written (atomically) only if changed."""
    from ..physics.parameters import dumps

    text = dumps(params, base_dir=out)          # its aero.table resolves from the file
    pfile = out / "params.toml"
    if not pfile.is_file() or pfile.read_text() != text:
        write_text(pfile, text)


def dataset(done: dict, speeds, aeros, seeds, h: str, params):
    """The ``sweep.nc`` Dataset from the records ``done`` (key -> record) of every run.

    Parameters
    ----------
    done : records of every (speed, aero, seed) of the grid, by :func:`key`
    speeds, aeros, seeds : the grid's coordinates (km/h; "on"/"off"; integers)
    h : the parameters' hash (an attribute)
    params : the sweep's Parameters (written as TOML into the ``parameters`` attribute)

    Returns an xarray Dataset with dims (speed_kmh, aero, seed): the :data:`RESPONSES`
    (NaN for a failed run), ``status`` (:data:`STATUS_CODES`), ``wall_time_s`` (s).
    """
    import numpy as np
    import xarray as xr

    from .._version import __version__
    from ..physics.parameters import dumps

    shape = (len(speeds), len(aeros), len(seeds))
    values = {k: np.full(shape, np.nan) for k in (*RESPONSES, "wall_time_s")}
    status = np.zeros(shape, np.int32)
    for i, v in enumerate(speeds):
        for j, a in enumerate(aeros):
            for m, s in enumerate(seeds):
                rec = done[key(v, a, s)]
                status[i, j, m] = STATUS_CODES[rec["status"]]
                if rec.get("wall_time_s") is not None:
                    values["wall_time_s"][i, j, m] = rec["wall_time_s"]
                if rec["status"] == "ok":
                    for k in RESPONSES:
                        if rec[k] is not None:
                            values[k][i, j, m] = rec[k]
    dims = ("speed_kmh", "aero", "seed")
    data = {k: (dims, values[k], dict(units=u, long_name=ln)) for k, (u, ln) in RESPONSES.items()}
    data["status"] = (dims, status, dict(
        long_name="run status (see flag_values / flag_meanings)",
        flag_values=np.array(list(STATUS_CODES.values()), np.int32),
        flag_meanings=" ".join(STATUS_CODES)))
    data["wall_time_s"] = (dims, values["wall_time_s"], dict(
        units="s", long_name="wall time of the run (simulate), in its worker"))
    coords = dict(
        speed_kmh=("speed_kmh", np.array(speeds, float),
                   dict(units="km/h", long_name="vehicle speed")),
        aero=("aero", np.array(aeros), dict(long_name="aerodynamic loads: 'on' or 'off'")),
        seed=("seed", np.array(seeds, np.int32),
              dict(long_name="irregularity.seed of the rail profile")))
    attrs = dict(title="maglev_ctrl sweep", params_hash=h, maglev_ctrl=__version__,
                 failed_runs=f"NaN in {', '.join(RESPONSES)}; see status",
                 parameters=dumps(params))
    return xr.Dataset(data, coords=coords, attrs=attrs)
