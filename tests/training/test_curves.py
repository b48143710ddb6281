import numpy as np

from training.curves import binned, training_curves
from training.train import History


def test_curves_bin_500_episodes_and_report_their_spread():
    values = np.concatenate([np.zeros(500), np.full(500, 10.0), np.arange(200)])  # last 200: an open bin
    x, mean, std = binned(values)
    assert x.tolist() == [500, 1000]
    assert mean.tolist() == [0.0, 10.0] and std.tolist() == [0.0, 0.0]


def test_training_curves_are_written_as_png(tmp_path):
    rng = np.random.default_rng(0)
    h = History(
        stage=["pretrain_head"] * 600 + ["train"] * 1400,
        returns=list(rng.normal(size=2000)),
        moves=list(rng.integers(1, 26, 2000)),
    )
    path = training_curves(h, tmp_path / "curves.png", "test")
    assert path.read_bytes()[:4] == b"\x89PNG" and path.stat().st_size > 20_000


def test_the_learning_curve_command_draws_greedy_success_against_wall_time_from_logs(tmp_path):
    from training.curves import main, read_log

    run = tmp_path / "run"
    run.mkdir()
    rows = ["step,stage,policy,greedy_success,greedy_moves,wall_s"] + [
        f"{10_000 * (i + 1)},train,{arm},{0.1 * i:.2f},4.0,{12.5 * (i + 1)}"
        for arm in ("left", "right")
        for i in range(8)
    ]
    (run / "log.csv").write_text("\n".join(rows) + "\n")
    curves = read_log(run / "log.csv")
    assert sorted(curves) == ["left", "right"] and curves["left"][2] == (37.5, 0.2)
    out = tmp_path / "learning_curve.png"
    assert main([str(run / "log.csv"), "--out", str(out)]) == 0
    assert out.read_bytes()[:4] == b"\x89PNG" and out.stat().st_size > 20_000
