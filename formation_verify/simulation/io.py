"""Files of a simulation: the trajectory npz, the summary as JSON and CSV."""
from __future__ import annotations

import csv
import json
import zipfile
from typing import Any, Mapping

import numpy as np

from formation_verify.defaults import NPZ_COMPRESSION_LEVEL
from formation_verify.numeric.compose import disturbance_channels, state_names
from formation_verify.simulation.trajectory import Trajectory

__all__ = ["NPZ_LAYOUT", "save_npz", "summary_rows", "save_summary"]

#: Arrays of the trajectory npz file, in order, with their shapes (see :class:`Trajectory`).
NPZ_LAYOUT = {
    "t": "(T,) sample times [s]",
    "states": "(T, n+1, k) global states, row 0 = R0; the model's plant state, e.g. k = 3 (x, y, th) or "
              "5 (x, y, th, v, w)",
    "errors": "(T, n, 3) e_x, e_y, e_th of each robot, eqs. (13) and (2)",
    "commands": "(T, n, 2) controller outputs: (v, w) of (15) or (u1, u2) of (26)",
    "velocities": "(T, n, 2) velocities v, w (the velocity states of a model that has them, else the commands)",
    "disturbance": "(T, n, c) disturbance per channel (numeric.disturbance_channels(model))",
    "offsets": "(T, n, 3) offsets dx, dy, dth of (13) active at each time",
    "leaders": "(n,) leader of each robot (0 = R0)",
    "state_names": "(k,) names of the last axis of states",
    "channels": "(c,) disturbance channel names",
    "model": "() the model's name",
}


def save_npz(traj: Trajectory, path: Any, *, compress: bool = True) -> None:
    """Write the trajectory as an npz with the arrays of :data:`NPZ_LAYOUT` that the trajectory stores
    (``traj.stored``), in its dtype; read it with ``numpy.load``.

    Compressed (deflate at :data:`~formation_verify.defaults.NPZ_COMPRESSION_LEVEL`, fast: a
    10 000-robot run's output is compressed several times faster than at zlib's default level, for a
    slightly larger file) unless ``compress`` is false.  Each array is streamed into the archive
    (``numpy.lib.format.write_array``), so no second copy of it is made in memory."""
    model = traj.scenario.model
    arrays: dict[str, Any] = {"t": traj.t}
    arrays.update((q, getattr(traj, q)) for q in traj.stored)
    arrays.update(leaders=np.array(traj.scenario.spec.formation.leaders), state_names=np.array(state_names(model)),
                  channels=np.array(disturbance_channels(model)), model=np.array(model))
    method = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    level = NPZ_COMPRESSION_LEVEL if compress else None
    with zipfile.ZipFile(path, "w", compression=method, compresslevel=level, allowZip64=True) as zf:
        for name, arr in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(arr), allow_pickle=False)


def summary_rows(summary: Mapping[str, Any]) -> list[dict[str, Any]]:
    """The per-robot summary flattened to one row per robot and phase (the CSV file)."""
    rows = []
    for r in summary["robots"]:
        for k, ph in enumerate(summary["phases"]):
            row = {"robot": r["robot"], "phase": k, "phase_start": ph["start"], "phase_end": ph["end"],
                   "formation_time": r["formation_time"][k]}
            row.update({f"peak_e_{c}": v for c, v in r["peak_error"].items()})
            row.update({f"steady_e_{c}": v for c, v in r["steady_state_error"][k].items()})
            row.update({f"peak_{c}": v for c, v in r.get("peak_velocity", {}).items()})
            row.update({f"peak_{c}": v for c, v in r.get("peak_force", {}).items()})
            rows.append(row)
    return rows


def save_summary(summary: Mapping[str, Any], json_path: Any, csv_path: Any) -> None:
    """Write the summary as JSON and as CSV (one row per robot and phase)."""
    with open(json_path, "w") as fh:
        json.dump(summary, fh, indent=2)
        fh.write("\n")
    rows = summary_rows(summary)
    with open(csv_path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)

