"""The flight figure: prediction alignment by horizon, shape checks, a PNG is written."""
import numpy as np
import pytest

from wm_monitor.evaluation.flight_figure import FlightFigureData, aligned_predictions, draw_flight_figure


def test_aligned_predictions_pick_the_step_horizon_ahead():
    base = np.array([0, 1, 2])
    # prediction made at base t covers t+1..t+3; value encodes (t, i)
    preds = np.array([[[10 * t + i] for i in range(1, 4)] for t in base], dtype=float)
    out = aligned_predictions(base, preds, steps=6, horizon=2)
    assert np.isnan(out[0, 0]) and np.isnan(out[1, 0])
    assert out[2, 0] == 2 and out[3, 0] == 12 and out[4, 0] == 22
    assert np.isnan(out[5, 0])
    with pytest.raises(ValueError, match="horizon"):
        aligned_predictions(base, preds, steps=6, horizon=4)


def test_figure_written_and_shapes_checked(tmp_path):
    t = np.arange(50) / 30.0
    meas = np.stack([np.sin(t), np.cos(t)], axis=1)
    trace = FlightFigureData(time=t, names=["a", "b"], measured=meas, predicted=meas + 0.1,
                        obs_error=np.abs(np.sin(t)), fault_intervals=[(0.8, 0.9)], stop_time=1.0)
    out = draw_flight_figure(trace, str(tmp_path / "f.png"), variables=["b"])
    with open(out, "rb") as handle:
        assert handle.read(8) == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="unknown variables"):
        draw_flight_figure(trace, str(tmp_path / "g.png"), variables=["c"])
    with pytest.raises(ValueError, match="predicted"):
        FlightFigureData(time=t, names=["a", "b"], measured=meas, predicted=meas[:, :1])
