"""Figures: learning curves (EMA, mean +- std over seeds) and trajectory comparisons, saved as PNG and PDF."""

import matplotlib.pyplot as plt
import numpy as np
import pytest
from usv_nav import make_eval_suite
from usv_nav.planners import APFPlanner, BugPlanner

from sb3_driqn.experiments.plots import (
    compare_trajectories,
    learning_curve,
    plot_group_weights,
    plot_learning_curves,
    plot_trajectories,
    read_run_progress,
    save_figure,
)
from sb3_driqn.navigation.callbacks import EvaluationHistory
from sb3_driqn.navigation.evaluation import NavigationEvaluation
from sb3_driqn.navigation.metrics import EpisodeRecord, summarize_episodes


@pytest.fixture(autouse=True)
def close_figures():
    yield
    plt.close("all")


def fake_evaluation(successes, n=4):
    episodes = [
        EpisodeRecord(
            scenario_id=i,
            outcome="success" if i < successes else "collision",
            length=10,
            discounted_return=float(successes),
            time=10.0,
            energy=12.0,
        )
        for i in range(n)
    ]
    return NavigationEvaluation(episodes=episodes, summary=summarize_episodes(episodes), strategy="greedy")


def history_with(success_counts, strategies=("greedy", "adaptive")):
    history = EvaluationHistory(list(strategies), [str(i) for i in range(4)])
    for step, successes in enumerate(success_counts, start=1):
        history.append(step * 1000, {strategy: fake_evaluation(successes) for strategy in strategies})
    return history


def test_learning_curve_is_the_mean_and_std_of_smoothed_seeds():
    seeds = [history_with([0, 4, 4]), history_with([0, 0, 4, 4])]  # the second run is longer: cut to 3
    timesteps, mean, std = learning_curve(seeds, "greedy", "SR", span=1)
    np.testing.assert_array_equal(timesteps, [1000, 2000, 3000])
    np.testing.assert_allclose(mean, [0.0, 0.5, 1.0])
    np.testing.assert_allclose(std, [0.0, np.sqrt(0.5), 0.0])  # the sample std (ddof=1)
    _, smoothed, _ = learning_curve(seeds, "greedy", "SR", span=3)
    assert 0.0 < smoothed[1] < 0.5 and smoothed[2] < 1.0  # the EMA lags behind the jump
    _, at_mean, _ = learning_curve(seeds, "greedy", "AT", span=1)
    assert np.isnan(at_mean[0]) and at_mean[1] == 10.0  # AT undefined where no seed succeeded


def test_learning_curve_rejects_runs_on_different_timesteps():
    other = EvaluationHistory(["greedy"], [str(i) for i in range(4)])
    other.append(500, {"greedy": fake_evaluation(1)})
    with pytest.raises(ValueError, match="different timesteps"):
        learning_curve([history_with([1], ("greedy",)), other], "greedy", "SR")
    with pytest.raises(ValueError, match="runs is empty"):
        learning_curve([], "greedy", "SR")


def test_plot_learning_curves_from_histories_and_files(tmp_path):
    saved = history_with([0, 1, 2, 3, 4])
    saved.save(tmp_path / "evaluations.npz")
    runs = {"IQN": [tmp_path / "evaluations.npz", history_with([0, 0, 1, 2, 4])], "DQN": [history_with([0] * 5, ("greedy",))]}
    figure = plot_learning_curves(runs, path=tmp_path / "curves", span=2)
    labels = [line.get_label() for line in figure.axes[0].get_lines()]
    assert labels == ["IQN-greedy", "IQN-adaptive", "DQN"]
    assert len(figure.axes) == 3 and figure.axes[2].get_ylabel() == "Final cumulative reward"
    assert (tmp_path / "curves.png").stat().st_size > 0 and (tmp_path / "curves.pdf").stat().st_size > 0
    with pytest.raises(ValueError, match="not a summary metric"):
        plot_learning_curves(runs, metrics=["reward"])


def test_learning_curves_say_they_are_smoothed_and_show_the_raw_evaluations():
    runs = {"IQN": [history_with([0, 4, 0, 4, 4]), history_with([0, 0, 4, 4, 4])]}
    figure = plot_learning_curves(runs, strategies=["greedy"], span=3)
    (caption,) = [text.get_text() for text in figure.texts]
    assert "exponential moving average (span 3 evaluations)" in caption and "points: the raw evaluations" in caption
    assert "mean over 2 seeds" in caption and "1 sample std over seeds" in caption
    points = figure.axes[0].collections[0].get_offsets()  # SR panel: the scatter of raw means, then the band
    assert np.allclose(points[:, 0], [1000, 2000, 3000, 4000, 5000])
    assert np.allclose(points[:, 1], [0.0, 0.5, 0.5, 1.0, 1.0])  # mean over seeds of the unsmoothed SR
    smoothed = figure.axes[0].get_lines()[0].get_ydata()
    assert smoothed[-1] < points[-1, 1], "the smoothed curve lags the raw values (why the raw points are shown)"
    unsmoothed = plot_learning_curves(runs, strategies=["greedy"], span=1)
    assert "not smoothed" in unsmoothed.texts[0].get_text() and len(unsmoothed.axes[0].collections) == 1  # band only


def test_group_weights_average_rows_logged_at_the_same_step(tmp_path):
    rows = [(100, 0.5, 0.5), (200, 0.6, 0.4), (300, 0.2, 0.8), (300, 0.4, 0.6)]  # SB3 dumped twice at step 300
    lines = ["time/total_timesteps,train/lambda_0,train/lambda_1,train/group_loss_0,train/group_loss_1"]
    lines += [f"{step},{a},{b},1.0,2.0" for step, a, b in rows]
    (tmp_path / "progress.csv").write_text("\n".join(lines) + "\n")
    figure = plot_group_weights([tmp_path], ["gaussian", "poisson"], span=1)
    for line in figure.axes[0].get_lines():
        assert list(line.get_xdata()) == [100, 200, 300], "one point per step: no vertical segment"
    mean_lambda_0 = figure.axes[0].get_lines()[1].get_ydata()
    assert np.allclose(mean_lambda_0, [0.5, 0.6, 0.3])


def _write_log(path, rows, columns=("time/total_timesteps", "train/lambda_0", "train/lambda_1")):
    """A progress.csv of ``rows`` under ``columns``, with group losses 1 and 2 added to every row."""
    lines = [",".join((*columns, "train/group_loss_0", "train/group_loss_1"))]
    lines += [",".join(str(value) for value in (*row, 1.0, 2.0)) for row in rows]
    path.write_text("\n".join(lines) + "\n")


def test_the_log_of_a_run_resumed_twice_is_its_segments_without_the_redone_steps(tmp_path):
    # resumed from the checkpoint at 300 (the first process had logged up to 400) and then at 600
    _write_log(tmp_path / "progress-until-300.csv", [(100, 0.1, 0.9), (200, 0.2, 0.8), (300, 0.3, 0.7), (400, 0.9, 0.1)])
    _write_log(tmp_path / "progress-until-600.csv", [(400, 0.4, 0.6), (500, 0.5, 0.5), (600, 0.6, 0.4), (700, 0.9, 0.1)])
    columns = ("time/total_timesteps", "train/lambda_0", "train/lambda_1", "train/qp_eta")
    _write_log(tmp_path / "progress.csv", [(700, 0.7, 0.3, 1.0), ("", "", "", ""), (800, 0.8, 0.2, 1.0)], columns)
    log = read_run_progress(tmp_path)
    steps = log["time/total_timesteps"]
    assert list(steps[np.isfinite(steps)]) == [100, 200, 300, 400, 500, 600, 700, 800]
    assert np.allclose(log["train/lambda_0"][np.isfinite(steps)], [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8])
    assert len(steps) == 9 and np.isnan(steps[7]), "the row without a step count stays with its segment"
    eta = log["train/qp_eta"]  # a column of the last segment only: NaN before it
    assert np.isnan(eta[:6]).all() and eta[6] == 1.0 and np.isnan(eta[7]) and eta[8] == 1.0
    figure = plot_group_weights([tmp_path], ["gaussian", "poisson"], span=1)
    assert list(figure.axes[0].get_lines()[0].get_xdata()) == [100, 200, 300, 400, 500, 600, 700, 800]
    with pytest.raises(FileNotFoundError, match="has no training log"):
        read_run_progress(tmp_path / "missing")


def test_trajectory_comparison_runs_each_method_on_the_same_scenario(tmp_path):
    scenario = make_eval_suite(1, seed=2)[0]
    figure, evaluations = compare_trajectories(
        {"APF": APFPlanner(), "BA": BugPlanner()}, scenario, seed=0, path=tmp_path / "trajectories"
    )
    assert set(evaluations) == {"APF", "BA"}
    for evaluation in evaluations.values():
        episode = evaluation.episodes[0]
        assert episode.trajectory.shape == (episode.length + 1, 2)
    labels = [text.get_text() for text in figure.axes[0].get_legend().get_texts()]
    assert any(label.startswith("APF (") for label in labels) and any(label.startswith("BA (") for label in labels)
    assert {"start", "goal (dashed: its radius)"} <= set(labels)
    outcomes = {evaluation.episodes[0].outcome for evaluation in evaluations.values()}
    assert {label for label in labels if label.startswith("end: ")} == {f"end: {outcome}" for outcome in outcomes}
    assert (tmp_path / "trajectories.png").is_file() and (tmp_path / "trajectories.pdf").is_file()


def test_trajectory_legend_lies_below_the_map_and_names_every_marker():
    scenario = make_eval_suite(1, seed=2)[0]
    paths = {"A": np.array([[5.0, 5.0], [10.0, 10.0]]), "B": np.array([[5.0, 5.0], [20.0, 12.0]])}
    figure = plot_trajectories(scenario, paths, outcomes={"A": "success", "B": "timeout"}, flow=False)
    axis = figure.axes[0]
    figure.canvas.draw()
    legend_box = axis.get_legend().get_window_extent()
    assert legend_box.y1 < axis.get_window_extent().y0, "the legend must not cover the map"
    labels = [text.get_text() for text in axis.get_legend().get_texts()]
    assert labels[:2] == ["A (success)", "B (timeout)"] and "end: success" in labels and "end: timeout" in labels
    assert "end: collision" not in labels and ("obstacle" in labels) == bool(scenario.obstacles)
    colours = [line.get_color() for line in axis.get_lines()[-4:] if line.get_label() in ("A (success)", "B (timeout)")]
    assert "C2" not in colours and "C3" not in colours, "red and green are the vortex cores' colours"


def test_save_figure_formats(tmp_path):
    figure = plt.figure()
    written = save_figure(figure, tmp_path / "f.png", formats=("svg",))
    assert written == [tmp_path / "f.svg"] and written[0].read_text().lstrip().startswith("<?xml")
    with pytest.raises(ValueError, match="formats is empty"):
        save_figure(figure, tmp_path / "f", formats=())


def _diagnostic_run(run_dir, srs, biases=None, quantile_step=1.0):
    import csv

    run_dir.mkdir(parents=True)
    with (run_dir / "evaluations.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["timesteps", "strategy", "SR"] + (["value_bias"] if biases is not None else []))
        for index, sr in enumerate(srs):
            extra = [biases[index]] if biases is not None else []
            writer.writerow([10_000 * (index + 1), "greedy", sr, *extra])
            writer.writerow([10_000 * (index + 1), "adaptive", 0.0, *([99.0] if biases is not None else [])])
    with (run_dir / "progress.csv").open("w", newline="") as stream:
        writer = csv.writer(stream)
        writer.writerow(["time/total_timesteps", "train/quantile_mean", "train/loss"])
        for steps in range(5_000, 10_000 * len(srs) + 1, 5_000):
            writer.writerow([steps, quantile_step * steps / 10_000, 1.0])


def test_training_diagnostics_average_each_arms_runs_on_a_common_grid_and_skip_what_a_run_never_logged(tmp_path):
    from sb3_driqn.experiments.plots import plot_training_diagnostics

    _diagnostic_run(tmp_path / "a0", [0.2, 0.4, 0.6], biases=[10.0, 20.0, 30.0])
    _diagnostic_run(tmp_path / "a1", [0.4, 0.6, 0.8, 1.0], biases=[30.0, 40.0, 50.0, 60.0], quantile_step=3.0)
    _diagnostic_run(tmp_path / "old", [0.5, 0.5, 0.5])  # older code: no value_bias column
    figure = plot_training_diagnostics({"new": [tmp_path / "a0", tmp_path / "a1"], "old": [tmp_path / "old"]})
    sr, bias, quantile, loss = figure.axes[:4]
    assert [line.get_label() for line in sr.get_lines()] == ["new (2 runs)", "old (1 run)"]
    assert [line.get_label() for line in bias.get_lines()] == ["new (2 runs)"], "no line for an arm without the column"
    x, y = sr.get_lines()[0].get_data()
    # the greedy rows only; past the shorter run's last evaluation the mean is the longer run's value alone
    assert list(x) == [10_000, 20_000, 30_000, 40_000] and list(y) == pytest.approx([0.3, 0.5, 0.7, 1.0])
    assert list(bias.get_lines()[0].get_data()[1]) == pytest.approx([20.0, 30.0, 40.0, 60.0])
    assert list(quantile.get_lines()[0].get_data()[1][:3]) == pytest.approx([2.0, 4.0, 6.0])  # mean of 1x and 3x
    with pytest.raises(ValueError, match="runs is empty"):
        plot_training_diagnostics({"new": []})
    with pytest.raises(FileNotFoundError, match="no periodic evaluations"):
        plot_training_diagnostics({"missing": [tmp_path / "nowhere"]}, panels=[("evaluations", "SR", "SR")])
