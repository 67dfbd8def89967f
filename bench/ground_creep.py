"""How far a landed vehicle moves in a minute of steady wind, motors idle: the feet's stiction.

Run: ``python bench/ground_creep.py``.  Each vehicle stands on its feet (``place_on_ground``) in a
steady wind from the south (the air moving north) and is integrated for 60 s at 1000 Hz; printed:
the CG's displacement north and its final velocity.  "before" is the same vehicle file with the
``foot = true`` marks (and the bristle keys) removed: every contact point then has the regularised
Coulomb friction all points had before the feet got bristles, which creeps at ``F / (n c_t)`` under
a force below ``mu N`` (docs/physics.md, Ground contact).
"""
from __future__ import annotations

import math
import re
import tempfile
from pathlib import Path

from vehicle_models.frames import euler_to_quat
from vehicle_models.tailsitter import DEFAULT_FILE as TAILSITTER_FILE
from vehicle_models.tailsitter import Tailsitter
from vehicle_models.tiltwing import DEFAULT_FILE as TILTWING_FILE
from vehicle_models.tiltwing import Tiltwing
from vehicle_models.vehicle import Environment

WINDS_M_S = (2.0, 3.0, 5.0, 7.0)


def without_feet(path: Path, folder: Path) -> Path:
    text = re.sub(r"^foot = true\n", "", path.read_text(), flags=re.M)
    text = re.sub(r"^bristle_\w+ = .*\n", "", text, flags=re.M)
    out = folder / path.name
    out.write_text(text)
    return out


def creep(veh, pitch_deg: float, wind_m_s: float, seconds: float = 60.0) -> tuple[float, float]:
    """(CG displacement north, m; final north velocity, m/s)."""
    veh.set_environment(Environment(wind_ned_m_s=(wind_m_s, 0.0, 0.0)))
    u = veh.command_vector({})
    x = veh.initial_state((0.0, 0.0, 0.0), euler_to_quat(0.0, math.radians(pitch_deg), 0.0),
                          actuator_states=veh.steady_actuator_states(u), on_ground=True)
    n0 = x[0]
    veh.step(x, u, 1e-3, round(seconds * 1000))
    return float(x[0] - n0), float(x[3])


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for cls, path, pitch in ((Tailsitter, TAILSITTER_FILE, 90.0), (Tiltwing, TILTWING_FILE, 0.0)):
            for label, veh in (("before", cls(without_feet(path, Path(tmp)))), ("after", cls())):
                for w in WINDS_M_S:
                    d, v = creep(veh, pitch, w)
                    print(f"{cls.__name__:10s} {label:6s} wind {w:3.0f} m/s: {d * 1e3:10.4f} mm north in 60 s, "
                          f"final velocity {v:9.2e} m/s")


if __name__ == "__main__":
    main()
