"""Figure builders on synthetic runs: D7's grid maps (full grid, one key, more keys, a sparse
search), D4's actuator choice, D8's constraint lines and the shared style."""

from __future__ import annotations

import math

import numpy as np
from matplotlib import image as mpimg

from analysis import figures as figs
from analysis.load import load_results
from analysis.style import COLORS, color
from analysis.synthetic import write_run
from analysis.tables import Options, run_finals


def _points(grid_values, finals):
    """(label, values, mean, n) in the form fig_d7 hands to d7_matrix."""
    out = []
    for values, (m, n) in zip(grid_values, finals, strict=True):
        label = ",".join(f"{k}={v!r}" for k, v in sorted(values.items()))
        out.append((label, values, m, n))
    return out


def test_d7_matrix_two_keys_puts_I_m_across_and_I_n_up():
    values = [{"I_m": -1.0, "I_n": -5.0}, {"I_m": -1.4, "I_n": -5.0},
              {"I_m": -1.0, "I_n": -1.0}, {"I_m": -1.4, "I_n": -1.0}]
    points = _points(values, [(10.0, 2), (20.0, 2), (30.0, 1), (0.0, 0)])
    xkey, ykey = figs._d7_axes(["I_m", "I_n"])
    xs, ys, mean, count = figs.d7_matrix(points, xkey, ykey)
    assert (xkey, ykey, xs, ys) == ("I_m", "I_n", [-1.4, -1.0], [-5.0, -1.0])
    assert mean[0].tolist() == [20.0, 10.0] and count[0].tolist() == [2, 2]
    assert mean[1, 1] == 30.0 and math.isnan(mean[1, 0]) and count[1, 0] == 0  # no runs


def test_d7_matrix_one_key_and_many_keys():
    points = _points([{"I_n": -10.0}, {"I_n": -1.0}, {"I_n": -5.0}],
                     [(1.0, 1), (2.0, 1), (3.0, 1)])
    xs, ys, mean, _ = figs.d7_matrix(points, *figs._d7_axes(["I_n"]))
    assert xs == [-10.0, -5.0, -1.0] and ys == [None] and mean.tolist() == [[1.0, 3.0, 2.0]]
    assert figs._d7_axes(["I_m", "I_n", "batch_size"]) == (None, None)
    xs, _, mean, _ = figs.d7_matrix(points, None, None)
    assert xs == [p[0] for p in points] and mean.shape == (1, 3)


def test_d7_variants_are_drawn(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    for k in range(6):  # a search: continuous, unique points (sparse)
        write_run(tmp_path / "tune" / f"t{k}", "cprl", "Walker2d-v5", 0, 4000,
                  I_m=float(rng.uniform(-3, -0.5)), I_n=float(rng.uniform(-10, -1)))
    for seed in (0, 1):
        for i_n in (-1.0, -5.0, -10.0):
            write_run(tmp_path / "ablation_In" / f"s{seed}_{i_n}", "cprl", "Walker2d-v5", seed,
                      4000, I_n=i_n)
    results = load_results(tmp_path)
    finals = run_finals(results, Options())
    calls = []
    for name in ("_d7_scatter", "_d7_heat_map"):
        real = getattr(figs, name)
        monkeypatch.setattr(figs, name, lambda *a, _n=name, _r=real: (calls.append(_n),
                                                                     _r(*a))[1])
    made = figs.fig_d7(results, finals, tmp_path / "out")
    assert calls == ["_d7_heat_map", "_d7_scatter"]  # ablation_In: full grid; tune: sparse
    names = sorted(f.name for f in made.figures)
    # the paper's layout only where the grid has a line through the defaults (not the search)
    assert names == ["fig_d7_constraints_ablation_In_cprl_Walker2d-v5",
                     "fig_d7_sensitivity_ablation_In_cprl_Walker2d-v5",
                     "fig_d7_sensitivity_tune_cprl_Walker2d-v5"]
    for f in made.figures:
        assert mpimg.imread(f.png).shape[1] > 800 and f.pdf.stat().st_size > 1000


def test_d4_actuator_choice_and_bad_indices(tmp_path):
    for algo in ("cprl", "sac"):
        write_run(tmp_path / "main" / algo, algo, "Hopper-v5", 0, 4000)  # 3 actuators
    results = load_results(tmp_path)
    made = figs.fig_d4(results, tmp_path / "out",
                       figs.FigureOptions(d4_actuators=(2, 7), d4_steps=30))
    (figure,) = made.figures
    assert "actuators 2 (chosen with --d4-actuators) over the first 30 control steps" \
        in figure.caption
    assert any("actuator index(es) [7] out of range (action dim 3)" in n for n in made.notes)
    none = figs.fig_d4(results, tmp_path / "out2", figs.FigureOptions(d4_actuators=(9,)))
    assert not none.figures


def test_d8_needs_bounds(tmp_path):
    write_run(tmp_path / "main" / "sac", "sac", "Hopper-v5", 0, 4000)
    made = figs.fig_d8(load_results(tmp_path), tmp_path / "out")
    assert not made.figures
    assert made.notes == ["Fig. D8: no cprl/non_infonce run logged kl or nce in train.csv"]
    write_run(tmp_path / "lb" / "cprl", "cprl", "Hopper-v5", 0, 4000, I_m=-4.0, I_n=-1.0)
    made = figs.fig_d8(load_results(tmp_path), tmp_path / "out")
    assert [f.name for f in made.figures] == ["fig_d8_bounds_lb_Hopper-v5"]


def test_one_colour_per_method_and_step_ticks():
    assert len(set(COLORS.values())) == len(COLORS)
    assert color("cprl") == COLORS["cprl"] and color("mystery") == color("mystery")
    assert [figs.step_tick(x) for x in (0, 500, 20_000, 1_500_000)] == ["0", "500", "20K",
                                                                         "1.5M"]
    assert figs.safe_name("") == "runs" and figs.safe_name("a b/c") == "a_b_c"


def test_grid_sort_key_is_numeric():
    from analysis.tables import grid_sort_key

    assert grid_sort_key("I_n=-10.0") == (("I_n", 0, -10.0, ""),)
    assert sorted(["I_n=-1.0", "I_n=-10.0", "I_n=-5.0"], key=grid_sort_key) == [
        "I_n=-10.0", "I_n=-5.0", "I_n=-1.0"]


def _cross_grid(root):
    """Fig. D7's grid as sweeps/repro_ablations.yaml runs it: a line of I_n values and a line
    of I_m values through the default point, plus the ablations."""
    for seed in (0, 1, 2):
        for i_n, i_m in ((-5.0, -1.4), (-1.0, -1.4), (-10.0, -1.4), (-5.0, -1.0), (-5.0, -2.0)):
            write_run(root / "abl" / f"cprl_s{seed}_{i_n}_{i_m}", "cprl", "Walker2d-v5", seed,
                      4000, I_n=i_n, I_m=i_m)
        for algo in ("non_infonce", "non_cp"):
            write_run(root / "abl" / f"{algo}_s{seed}", algo, "Walker2d-v5", seed, 4000)
    return load_results(root)


def test_d7_slices_read_the_grid_one_constraint_at_a_time(tmp_path):
    results = _cross_grid(tmp_path)
    slices = figs.d7_slices(results, "abl", "cprl", "Walker2d-v5")
    assert [v for v, _ in slices["I_n"]] == [-10.0, -5.0, -1.0]  # at I_m = -1.4
    assert [v for v, _ in slices["I_m"]] == [-2.0, -1.4, -1.0]  # at I_n = -5
    assert all("I_m=-1.4" in g for _, g in slices["I_n"])
    made = figs.fig_d7_constraints(results, run_finals(results, Options()), tmp_path / "out",
                                   reps=200)
    (fig,) = made.figures
    assert fig.name == "fig_d7_constraints_abl_cprl_Walker2d-v5"
    assert mpimg.imread(fig.png).shape[0] > 600  # two rows of panels


def test_d6_compares_the_default_cprl_with_the_ablations_not_every_grid_point(tmp_path,
                                                                             monkeypatch):
    results = _cross_grid(tmp_path)
    seen = []
    real = figs._curves_figure
    monkeypatch.setattr(figs, "_curves_figure",
                        lambda evals, rows, title: (seen.append(rows), real(evals, rows,
                                                                            title))[1])
    figs.fig_d6(results, tmp_path / "out")
    (rows,) = seen
    assert sorted(a for a, _ in rows) == ["cprl", "non_cp", "non_infonce"]
    assert [g for a, g in rows if a == "cprl"] == ["I_m=-1.4,I_n=-5.0"]
