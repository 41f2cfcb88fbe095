"""Does a network learned on one reference help on another in the same workspace? Learn on the
UR5 sinusoid (examples/ur5.toml, 120 s) and on the UR5 waypoint cycle (examples/ur5_waypoints.toml,
90 s); then load each stored network, frozen (gamma = 0), on both references for 20 s, with the
gains the rule chooses, against no network (gamma = 0, theta = 0). The gain is the geometric mean
over the joints of RMS z1 without / with the loaded network, over [10, 20] s.

    python benchmarks/transfer.py [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
FILES = {"sinusoid": ROOT / "examples" / "ur5.toml", "waypoints": ROOT / "examples" / "ur5_waypoints.toml"}
LEARN = {"sinusoid": 120.0, "waypoints": 90.0}


def _setup(path: Path, network: dict, duration: float):
    from armbound.io.build import build
    from armbound.io.config import validate_scenario

    raw = tomllib.loads(path.read_text())
    raw.pop("initial", None)  # start on the reference
    raw["controller"] = {"kind": "state_feedback"}  # K and K1 by the rule
    raw["network"] = network
    raw["simulation"]["duration"] = duration
    return build(validate_scenario(raw, path), path)


def main(argv=None) -> int:
    from armbound.control.netfile import network_bytes
    from armbound.io.results import compute_metrics
    from armbound.sim.simulation import simulate
    from armbound.studies import compare

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    out = {}
    with tempfile.TemporaryDirectory() as d:
        stored = {}
        for name, path in FILES.items():
            s = _setup(path, {}, LEARN[name])
            r = simulate(s)
            assert r.complete, r.message
            c, n = s.controller, s.plant.n
            theta = c.theta(r.final_state[2 * n :])
            f = Path(d) / f"{name}.npz"
            f.write_bytes(network_bytes(c.network, theta, s.plant.source, list(s.plant.joint_names)))
            stored[name] = f
        for learned, npz in stored.items():
            for target, path in FILES.items():
                s = _setup(path, {"load": str(npz), "gamma": [0.0] * 6}, 20.0)
                rms = {}
                for label, x in (("loaded", s), ("none", compare.variant(s, "off"))):
                    r = simulate(x)
                    rms[label] = [j["rms_z1"] for j in compute_metrics(x, r, (10.0, 20.0))["joints"]]
                g = compare.geometric_mean_ratio(rms["none"], rms["loaded"])
                out[f"{learned} -> {target}"] = g
                print(f"learned on the {learned}, frozen on the {target}: gain {g:.4g}", flush=True)
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
