"""`armbound compare`: the ablation and the with-model reference beside the NN controller."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import EXAMPLES, PAPER

from armbound.cli import main
from armbound.control import ModelBasedController, StateFeedbackNN
from armbound.io.build import load
from armbound.sim.simulation import simulate
from armbound.studies import compare


def test_figures_of_merit_on_synthetic_traces():
    """Geometric means of the per-joint RMS ratios, computed from known error traces."""
    t = np.linspace(0.0, 1.0, 1001)
    base = np.sin(2 * np.pi * 5 * t)
    nn = np.stack([1e-3 * base, 2e-3 * base], axis=1)
    off = np.stack([2e-3 * base, 8e-3 * base], axis=1)  # ratios 2 and 4
    mb = np.stack([1e-4 * base, 1e-3 * base], axis=1)  # ratios 10 and 2
    rms = {k: np.sqrt(np.mean(v**2, axis=0)) for k, v in (("nn", nn), ("off", off), ("mb", mb))}
    assert compare.learning_gain(rms["off"], rms["nn"]) == pytest.approx(np.sqrt(8.0), rel=1e-12)
    assert compare.model_gap(rms["nn"], rms["mb"]) == pytest.approx(np.sqrt(20.0), rel=1e-12)


@pytest.mark.parametrize("key", ["B", "C"])
def test_ablation_is_the_same_controller_with_adaptation_off(key):
    setup = load(PAPER[key])
    off = compare.variant(setup, "off").controller
    c = setup.controller
    assert type(off) is type(c)
    np.testing.assert_array_equal(off.network.centres, c.network.centres)
    np.testing.assert_array_equal(off.network.eta2, c.network.eta2)
    assert np.all(off.network.gamma == 0) and off.theta0 == 0.0
    assert off.gains is c.gains and off.reference is c.reference
    mb = compare.variant(setup, "model_based").controller
    assert isinstance(mb, ModelBasedController) and mb.gains is c.gains


def test_model_based_file_compares_its_bounded_part(tmp_path):
    setup = load(PAPER["A"])
    assert compare.variant(setup, "nn") is None
    off = compare.variant(setup, "off").controller
    assert isinstance(off, StateFeedbackNN) and np.all(off.network.gamma == 0)


def test_compare_paper_preset(tmp_path, capsys):
    """The paper's network learns nothing (its corner centres sit where phi < e^-6): learning,
    twin and frozen gains of 1 to within 1 %, a learned term that misses f_d by more than 95 %,
    while the model-based reference tracks far better (model gap > 10)."""
    out = tmp_path / "cmp"
    assert main(["compare", str(PAPER["B"]), "--duration", "4", "-o", str(out), "--no-figures"]) == 0
    printed = capsys.readouterr().out
    assert "learning gain" in printed
    summary = json.loads((out / "compare.json").read_text())
    assert summary["window_s"] == [2.0, 4.0]
    assert summary["learning_gain"] == pytest.approx(1.0, abs=0.01)
    assert summary["model_gap"] > 10
    assert summary["twin_gain"] == pytest.approx(1.0, abs=0.01)
    assert summary["frozen_gain"] == pytest.approx(1.0, abs=0.01)
    assert len(summary["approximation_error"]) == 3
    assert all(e > 0.95 for e in summary["approximation_error"])
    names = {"nn", "off", "twin", "model_based", "computed_torque", "pd_gravity", "frozen", "zero"}
    assert set(summary["variants"]) == names
    assert summary["variants"]["frozen"]["window_s"] == [0.0, 2.0]
    assert set(summary["baselines"]) == {"model_based", "computed_torque", "pd_gravity"}
    assert summary["baselines"]["model_based"]["nn_over_baseline"] == pytest.approx(summary["model_gap"])
    rows = (out / "compare.csv").read_text().splitlines()
    assert rows[0].startswith("variant,joint,window_start_s,window_end_s,rms_z1") and len(rows) == 1 + 8 * 3
    for v in names:
        assert (out / v / "metrics.json").is_file()
    assert (out / "nn" / "network.npz").is_file() and not (out / "model_based" / "network.npz").exists()


@pytest.mark.parametrize("kind", ["state_feedback", "output_feedback"])
def test_high_gain_design_is_feedback(kind, tmp_path):
    """The former default (design = "high_gain": gamma = 1e4, varsigma = 1e-2) on the paper's RRP
    scenario, 4 s: at the end of the run, t in [3.5, 4] s (|q3| >= 0.25 m there), every joint's
    max |z1| is at least 2x below the ablation's (measured 3.3x to 143x), but the one-node twin,
    which can represent no function of the state, does as well to within a factor 1.5 on every
    joint: what the design buys is feedback."""
    text = (EXAMPLES / f"rrp_default_{kind}.toml").read_text()
    text = text.replace('urdf = "../urdf/rrp.urdf"', f'urdf = "{(EXAMPLES.parent / "urdf" / "rrp.urdf").as_posix()}"')
    assert 'design = "learning"' in text
    text = text.replace('design = "learning"', 'design = "high_gain"')
    f = tmp_path / "high_gain.toml"
    f.write_text(text)
    setup = load(f)
    assert setup.controller.network.gamma.tolist() == [1e4] * 3 and setup.controller.network.varsigma == 1e-2
    peaks = {}
    for name in ("nn", "off", "twin"):
        tr = simulate(compare.variant(setup, name, duration=4.0), duration=4.0).trajectory
        late = tr.t >= 3.5
        peaks[name] = np.abs(tr.z1[late]).max(axis=0)
    assert np.all(peaks["off"] > 2.0 * peaks["nn"]), peaks
    assert np.all(peaks["twin"] < 1.5 * peaks["nn"]), peaks
