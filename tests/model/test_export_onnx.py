"""The ONNX export run by ONNX Runtime: the module's forecasts, and model.ts's flags and errors word for word."""

from dataclasses import asdict

import numpy as np
import onnx
import pandas as pd
import pytest
import torch

from stbeamsnet.evaluation.adaptive import mission_ratio
from stbeamsnet.model.export import ONNX_FLAGS, export_onnx, export_torchscript, input_ranges, load_exported
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.runtime import LEVELS, OnnxForecast
from stbeamsnet.model.training import ForecastModule, forecast
from stbeamsnet.names import MODEL, columns
from tables import DVL, STATS
from tables import IMU as RAW

# The 6 raw channels and the levelled acceleration [m/s^2] of the dataset stage.
IMU = np.concatenate([RAW, 0.05 * np.random.default_rng(1).normal(size=(*RAW.shape[:2], 3))], axis=2).astype(np.float32)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A tiny module with the levelled, rotation and integral channels (the last two computed inside the graph), its
    ONNX and TorchScript files."""
    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = asdict(ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=True, rotation=True, levelled=True))
    stats = {**STATS, "imu_mean": STATS["imu_mean"] * 6, "imu_std": STATS["imu_std"] + [0.05] * 3 + [1.0] * 27}
    module = ForecastModule(model, stats, imu_len=10, dvl_len=3).eval()
    folder = tmp_path_factory.mktemp("onnx")
    ranges = input_ranges(IMU, DVL)
    onnx_path = export_onnx(module, folder / "model.onnx", {"fold": "Trajectory1"}, ranges=ranges)
    ts, _ = load_exported(export_torchscript(module, folder / "model.ts", ranges=ranges))
    return module, onnx_path, ts


def test_onnx_file_forecasts_as_the_module_at_any_batch_size(exported):
    module, path, _ = exported
    runtime = OnnxForecast(path)
    for batch in (1, 5, 64):  # exported on a batch of 2
        out, flag = runtime.forecast_flagged(IMU[:batch], DVL[:batch])
        assert out.shape == (batch, 3) and out.dtype == np.float32 and (flag == 0).all()
        np.testing.assert_allclose(out, forecast(module, IMU[:batch], DVL[:batch]), rtol=0, atol=1e-5)
    assert np.abs(out - DVL.mean(axis=1)).max() > 1e-3  # the network does contribute
    for level in LEVELS:  # every graph optimisation level computes the same forecast
        np.testing.assert_allclose(OnnxForecast(path, level=level)(IMU, DVL), out, rtol=0, atol=1e-5)


def test_the_attention_reads_no_shape_at_run_time(tmp_path):
    """Each attention block's heads are split and merged by Reshapes to constant shapes: a model with more blocks has
    more nodes but no more Shape nodes, and forecasts as its module at batch sizes other than the traced one's."""
    stats = {**STATS, "imu_mean": STATS["imu_mean"] + [0.0] * 3, "imu_std": STATS["imu_std"] + [0.05] * 3}
    shapes, nodes = [], []
    for b in (1, 3):
        torch.manual_seed(0)
        model = asdict(ModelConfig(gamma=1, D=8, h=2, ffe=16, b=b, k=1, integrals=False, rotation=False))
        module = ForecastModule(model, stats, imu_len=10, dvl_len=3).eval()
        graph = onnx.load(str(export_onnx(module, tmp_path / f"b{b}.onnx"))).graph
        shapes.append(sum(n.op_type == "Shape" for n in graph.node))
        nodes.append(len(graph.node))
        for batch in (1, 7):
            np.testing.assert_allclose(
                OnnxForecast(tmp_path / f"b{b}.onnx")(IMU[:batch], DVL[:batch]),
                forecast(module, IMU[:batch], DVL[:batch]),
                rtol=0,
                atol=1e-5,
            )
    assert nodes[1] > nodes[0] and shapes[1] == shapes[0], (nodes, shapes)


def test_onnx_file_holds_its_metadata_and_declares_its_inputs(exported):
    _, path, _ = exported
    runtime = OnnxForecast(path)
    meta = runtime.meta
    assert meta["format"] == "onnx" and meta["fold"] == "Trajectory1"
    assert meta["model"]["integrals"] is True and meta["model"]["rotation"] is True
    assert meta["guard"]["flags"] == {str(k): v for k, v in ONNX_FLAGS.items()}
    inputs = {i.name: i.shape for i in runtime.session.get_inputs()}
    assert meta["inputs"]["imu"]["channels"][6:] == ["level_x", "level_y", "level_z"]
    assert inputs["imu"][1:] == [10, 9] and inputs["dvl"][1:] == [3, 3] and inputs["imu"][0] == inputs["dvl"][0]
    assert [o.name for o in runtime.session.get_outputs()] == ["velocity", "flag"]
    onnx.checker.check_model(onnx.load(str(path)))


@pytest.mark.parametrize("kind, flag", [("imu nan", 1), ("gyro in deg/s", 2), ("dvl in cm/s", 3)])
def test_onnx_file_flags_bad_rows_as_the_torchscript_file(exported, kind, flag):
    _, path, ts = exported
    imu, dvl = IMU[:4].copy(), DVL[:4].copy()
    if kind == "imu nan":
        imu[1, 3, 0] = np.nan
    elif kind == "gyro in deg/s":
        imu[1, :, 3:] *= 180 / np.pi * 10
    else:
        dvl[1] *= 100
    v, flags = OnnxForecast(path).forecast_flagged(imu, dvl)
    with torch.no_grad():
        v_ts, flags_ts = ts.forecast_flagged(torch.from_numpy(imu), torch.from_numpy(dvl))
    assert flags.tolist() == flags_ts.tolist() == [0, flag, 0, 0]
    np.testing.assert_allclose(v, v_ts.numpy(), rtol=0, atol=1e-5)
    np.testing.assert_allclose(v[1], dvl[1].mean(axis=0), rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "imu_shape, dvl_shape, nan_dvl",
    [((2, 9, 9), (2, 3, 3), False), ((2, 10), (2, 3, 3), False), ((2, 10, 9), (2, 2, 3), False)]
    + [((2, 10, 9), (3, 3, 3), False), ((2, 10, 9), (2, 3, 3), True)]
    + [((2, 10, 6), (2, 3, 3), False)],  # the raw channels without the levelled acceleration
)
def test_onnx_runtime_raises_the_torchscript_files_errors(exported, imu_shape, dvl_shape, nan_dvl):
    _, path, ts = exported
    imu, dvl = np.zeros(imu_shape, np.float32), np.ones(dvl_shape, np.float32)
    if nan_dvl:
        dvl[0, 1, 2] = np.nan
    with pytest.raises(torch.jit.Error) as ts_err:
        ts(torch.from_numpy(imu), torch.from_numpy(dvl))
    with pytest.raises(ValueError) as err:
        OnnxForecast(path)(imu, dvl)
    assert str(ts_err.value).strip().splitlines()[-1] == f"builtins.ValueError: {err.value}"


def test_the_graph_itself_answers_nan_and_flag_4_where_it_cannot_raise(exported):
    _, path, _ = exported
    dvl = DVL[:3].copy()
    dvl[1, 0, 0] = np.inf
    velocity, flag = OnnxForecast(path).session.run(None, {"imu": IMU[:3], "dvl": dvl})
    assert flag.tolist() == [0, 4, 0] and np.isnan(velocity[1]).all() and np.isfinite(velocity[[0, 2]]).all()


def test_onnx_file_of_the_ridge_target_carries_its_regression(tmp_path):
    torch.manual_seed(0)
    model = asdict(ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=False))
    module = ForecastModule(model, STATS, imu_len=10, dvl_len=3, target="ridge", imu_intervals=2).eval()
    plain = forecast(module, RAW, DVL)  # the regression still zero
    module.ridge_w.copy_(0.3 * torch.randn_like(module.ridge_w))
    module.ridge_b.copy_(torch.randn(3))
    out = OnnxForecast(export_onnx(module, tmp_path / "model.onnx", {"fold": "Trajectory1"}))(RAW, DVL)
    np.testing.assert_allclose(out, forecast(module, RAW, DVL), rtol=0, atol=1e-5)
    assert np.abs(out - plain).max() > 1e-2


@pytest.mark.parametrize("target", ["propagated", "blended"])
def test_both_exports_of_the_dead_reckoned_targets_carry_the_past_vectors(tmp_path, target):
    torch.manual_seed(0)
    model = asdict(ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=True))
    stats = {
        **STATS,
        "imu_mean": STATS["imu_mean"] + [0.0] * 3,
        "imu_std": STATS["imu_std"] + [0.05] * 3,
        "axes": [1.0, -1.0, 1.0],
        "imu_period_s": 0.1,
        "carry_share": 0.8,
    }
    module = ForecastModule(model, stats, imu_len=10, dvl_len=3, target=target, imu_intervals=5).eval()
    expected = forecast(module, IMU, DVL)
    onnx_out = OnnxForecast(export_onnx(module, tmp_path / "model.onnx", {"fold": "Trajectory1"}))(IMU, DVL)
    np.testing.assert_allclose(onnx_out, expected, rtol=0, atol=1e-5)
    scripted, _ = load_exported(export_torchscript(module, tmp_path / "model.ts", {"fold": "Trajectory1"}))
    with torch.no_grad():
        ts_out = scripted(torch.from_numpy(IMU), torch.from_numpy(DVL)).numpy()
    np.testing.assert_allclose(ts_out, expected, rtol=0, atol=1e-6)
    # The same weights taking the residual from the moving average forecast otherwise: the exports had to carry
    # the past vectors to agree.
    plain = ForecastModule(model, stats, imu_len=10, dvl_len=3, imu_intervals=5).eval()
    plain.load_state_dict({k: v for k, v in module.state_dict().items() if k not in ("axes", "carry_w", "carry_share")})
    assert np.abs(forecast(plain, IMU, DVL) - expected).max() > 1e-2
    if target == "blended":  # and the exports took the share of the way, not the whole way
        whole = ForecastModule(model, stats, imu_len=10, dvl_len=3, target="propagated", imu_intervals=5).eval()
        whole.load_state_dict({k: v for k, v in module.state_dict().items() if k != "carry_share"})
        assert np.abs(forecast(whole, IMU, DVL) - onnx_out).max() > 1e-3


def test_the_forecasts_t_is_read_from_the_files_metadata_per_step_and_flag(exported, tmp_path):
    module, bare, _ = exported
    with pytest.raises(ValueError, match="no degrees of freedom: export it again"):
        OnnxForecast(bare).dof(np.zeros(2, dtype=np.int64))
    spread = {"sigma_mps": [[0.1] * 3, [0.2] * 3], "dof": [[15.0, 16.0, 17.0], [5.0, 6.0, 7.0]]}
    spread.update({"ma_scale": [[1.0] * 3] * 2, "ma_dof": [[9.0] * 3, [4.0] * 3], "dvl_variance": [1e-3] * 3})
    path = export_onnx(module, tmp_path / "model.onnx", {"uncertainty": spread}, ranges=input_ranges(IMU, DVL))
    runtime, flag = OnnxForecast(path), np.array([0, 1])
    np.testing.assert_array_equal(runtime.dof(flag), [[15.0, 16.0, 17.0], [9.0, 9.0, 9.0]])
    np.testing.assert_array_equal(runtime.dof(flag, step=7), [[5.0, 6.0, 7.0], [4.0, 4.0, 4.0]])  # the last step's


def test_a_missions_variance_ratio_is_read_from_the_files_metadata_as_the_scoring_computes_it(exported, tmp_path):
    module, bare, _ = exported
    rng = np.random.default_rng(3)
    r = rng.normal(0, 0.05, (40, 3))
    np.testing.assert_array_equal(OnnxForecast(bare).mission_ratio(r), np.ones(3))  # no constants: no rescaling
    spread = {"residual_variance": [1e-3, 2e-3, 4e-3], "ma_residual_variance": [5e-3] * 3, "prior_epochs": 30.0}
    path = export_onnx(module, tmp_path / "model.onnx", {"uncertainty": spread}, ranges=input_ranges(IMU, DVL))
    runtime = OnnxForecast(path)
    residuals = pd.DataFrame({"mission": "a", "t_s": np.arange(40.0)})
    residuals[columns(MODEL)] = r
    later = pd.DataFrame({"mission": ["a"], "t_s": [40.0]})  # the first missing epoch after all 40
    scored = mission_ratio(later, residuals, spread["residual_variance"], MODEL, 30.0)[0]
    np.testing.assert_allclose(runtime.mission_ratio(r), scored, rtol=1e-12)
    residuals[columns(MODEL)] = r * 3
    ma = mission_ratio(later, residuals, spread["ma_residual_variance"], MODEL, 30.0)[0]
    np.testing.assert_allclose(runtime.mission_ratio(r * 3, ma=True), ma, rtol=1e-12)
    assert (runtime.mission_ratio(r * 3, ma=True) != runtime.mission_ratio(r * 3)).all()
