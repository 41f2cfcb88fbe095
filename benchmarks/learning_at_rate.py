"""Learning at a real robot's rate: the network after 120 s at 1 kHz with encoder noise
(noise_q = 1e-4 rad), quantisation (2^-17 turn, 4.79e-5 rad) and one sample of delay, measured by
``armbound compare`` (frozen weights against none, and the one-node twin).

Files: the shipped ``examples/ur5_sampled.toml`` and ``examples/panda_sampled.toml`` with the
quantisation and the delay added, and for arms that do not ship the file
``armbound init ROBOT --mode sampled --control-rate 1000 --delay 1`` writes (state feedback,
``velocity = "difference"``), all for 120 s. Target: frozen gain >= 20 and twin gain >= 5.

    python benchmarks/learning_at_rate.py [--arms ur5,panda,z1,ur10,talos_arm] [--duration 120]
        [--out benchmarks/results_learning_at_rate.json]

Each arm's row (compare.json's gains, per-joint approximation errors, the worst max |z1| over the
window, the high-frequency torque fraction) is written as it finishes; a rerun skips arms already
in the file. ``--table`` prints the Markdown table.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tomllib

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = {"ur5": "ur5_sampled.toml", "panda": "panda_sampled.toml"}
QUANTUM = 4.79e-5  # [rad] 2 pi / 2^17
ARMS = ("ur5", "panda", "z1", "ur10", "talos_arm", "xarm7", "tiago")


def _file(arm: str, folder: Path) -> Path:
    out = folder / f"{arm}.toml"
    if arm in SHIPPED:
        text = (ROOT / "examples" / SHIPPED[arm]).read_text()
        raw = tomllib.loads(text)
        sim = raw["simulation"]
        assert "quantization_q" not in sim and "delay_samples" not in sim
        text = text.replace("[simulation]\n", f"[simulation]\nquantization_q = {QUANTUM}\ndelay_samples = 1\n", 1)
        out.write_text(text)
    else:
        cmd = ["armbound", "init", arm, "--mode", "sampled", "--control-rate", "1000", "--delay", "1", "-o", str(out)]
        done = subprocess.run(cmd, capture_output=True, text=True)
        if done.returncode != 0:
            raise RuntimeError(done.stderr.strip().splitlines()[-1])
    return out


def run(arm: str, duration: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        try:
            path = _file(arm, folder)
        except RuntimeError as exc:
            return {"arm": arm, "refused": str(exc)}
        cmd = ["armbound", "compare", str(path), "--duration", f"{duration:g}", "--no-figures", "-o", str(folder / "c")]
        start = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - start
        where = folder / "c" / "compare.json"
        if not where.exists():
            return {"arm": arm, "failed": done.stderr.strip().splitlines()[-1:], "wall_s": wall}
        c = json.loads(where.read_text())
        stopped = [ln.strip() for ln in done.stdout.splitlines() + done.stderr.splitlines() if "STOPPED" in ln]
        nn = json.loads((folder / "c" / "nn" / "metrics.json").read_text())
    joints = nn["joints"]
    hfs = [j["hf_torque_fraction"] for j in joints if j.get("hf_torque_fraction") is not None]
    return {
        "arm": arm,
        "joints": len(joints),
        "frozen_gain": c.get("frozen_gain"),
        "twin_gain": c.get("twin_gain"),
        "learning_gain": c.get("learning_gain"),
        "model_gap": c.get("model_gap"),
        "approximation_error": c.get("approximation_error"),
        "max_abs_z1": max(j["max_abs_z1"] for j in joints),
        "hf_torque_fraction": max(hfs, default=None),  # None: recorded too coarsely (output_dt > 4.2 ms)
        "complete": nn["complete"],
        "exit_status": done.returncode,
        "stopped": stopped,
        "wall_s": wall,
    }


def _gain(r: dict, key: str, variant: str) -> str:
    return f"**{r[key]:.3g}**" if r[key] is not None else f"- ({variant} stopped early)"


def table(rows: list[dict]) -> str:
    out = [
        "| arm | frozen gain | twin gain | learning gain | worst approximation error [%]"
        " | max \\|z1\\| over the window [rad] | hf torque |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        if "refused" in r or "failed" in r:
            out.append(f"| {r['arm']} | {r.get('refused') or r.get('failed')} | | | | | |")
            continue
        worst = max(r["approximation_error"] or [float("nan")])
        hf = "-" if r["hf_torque_fraction"] is None else f"{100 * r['hf_torque_fraction']:.1f} %"

        out.append(
            f"| {r['arm']} ({r['joints']}) | {_gain(r, 'frozen_gain', 'zero')} | {_gain(r, 'twin_gain', 'twin')} |"
            f" {_gain(r, 'learning_gain', 'off')} | {100 * worst:.2g} | {r['max_abs_z1']:.2g}"
            f" | {hf} |"
        )
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", default=",".join(ARMS))
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results_learning_at_rate.json")
    ap.add_argument("--table", action="store_true")
    a = ap.parse_args(argv)
    rows = json.loads(a.out.read_text()) if a.out.exists() else []
    if a.table:
        print(table(rows))
        return 0
    have = {r["arm"] for r in rows}
    for arm in a.arms.split(","):
        if arm in have:
            continue
        row = run(arm, a.duration)
        rows.append(row)
        a.out.write_text(json.dumps(rows, indent=1) + "\n")
        print(json.dumps(row), flush=True)
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
