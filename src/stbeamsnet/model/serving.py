"""The fold's model as an MLflow model: a pyfunc around its model.onnx, served by `mlflow models serve`.

MLflow's onnx flavour would serve the file too, but it cannot raise: a row with NaN past DVL would be
answered NaN (model/export.py). This pyfunc runs the file through runtime.OnnxForecast, so a request
gets what model.ts gives: the velocity and each row's flag, or a 400 with the file's one-line error, and the
velocity's scale and degrees of freedom per axis, a Student-t calibrated on the fold's validation missions
(runtime.OnnxForecast.sigma and .dof).

    mlflow models serve -m models:/st-beamsnet@best --env-manager local --host 127.0.0.1 --port 5001
    curl -d '{"inputs": {"imu": [[[...6 values] x L]], "dvl": [[[...3 values] x n]]}}' \\
        -H 'Content-Type: application/json' http://127.0.0.1:5001/invocations
"""

from __future__ import annotations

from importlib.metadata import version
from pathlib import Path

import mlflow
import mlflow.pyfunc
import numpy as np
from mlflow.exceptions import MlflowException
from mlflow.models import Model, ModelSignature
from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE
from mlflow.types import Schema, TensorSpec

from stbeamsnet.model.runtime import OnnxForecast

ARTIFACT = "onnx"  # the pyfunc's artifact key of the model.onnx file


class OnnxPyfunc(mlflow.pyfunc.PythonModel):
    """predict({"imu": (B, L, C), "dvl": (B, n, 3)}) -> {"velocity": (B, 3), "std": (B, 3) [m/s], "dof": (B, 3),
    "flag": (B,)}: the forecast is velocity + std times a Student-t of dof degrees of freedom per axis.

    predict has no type hints, which MLflow warns of (its own filter shows the warning whatever ours say):
    the signature declares the tensors, and hints would validate the inputs a second time.
    """

    def load_context(self, context):
        self.forecast = OnnxForecast(context.artifacts[ARTIFACT], threads=1)

    def predict(self, context, model_input, params=None):
        try:
            velocity, flag = self.forecast.forecast_flagged(model_input["imu"], model_input["dvl"])
        except ValueError as err:  # the caller's input: a 400 with the file's message, not a 500
            raise MlflowException(str(err), error_code=INVALID_PARAMETER_VALUE) from None
        std, dof = self.forecast.sigma(model_input["dvl"], flag), self.forecast.dof(flag)
        return {"velocity": velocity, "std": std, "dof": dof, "flag": flag}


def signature(imu_len: int, dvl_len: int, imu_channels: int) -> ModelSignature:
    """Return the signature: IMU window and past DVL vectors in, velocity, its scale and degrees of freedom and the
    flag out."""
    f32 = np.dtype(np.float32)
    return ModelSignature(
        inputs=Schema([TensorSpec(f32, (-1, imu_len, imu_channels), "imu"), TensorSpec(f32, (-1, dvl_len, 3), "dvl")]),
        outputs=Schema(
            [
                TensorSpec(f32, (-1, 3), "velocity"),
                TensorSpec(f32, (-1, 3), "std"),
                TensorSpec(f32, (-1, 3), "dof"),
                TensorSpec(np.dtype(np.int64), (-1,), "flag"),
            ]
        ),
    )


def log_model(uri: str, run_id: str, onnx_path: Path, example: dict[str, np.ndarray], name: str = "model"):
    """Return the ModelInfo of the pyfunc logged in run `run_id` of the store `uri` around `onnx_path`, with its
    signature and `example` ({"imu": (1, L, C), "dvl": (1, n, 3)}) as input example."""
    mlflow.set_tracking_uri(uri)
    imu_len, dvl_len = example["imu"].shape[1], example["dvl"].shape[1]
    requirements = [f"{p}=={version(p)}" for p in ("mlflow", "onnxruntime", "numpy")]
    # Model.log, what pyfunc.log_model calls, takes the run: the fold's child run stays open for the caller.
    return Model.log(
        artifact_path=None,
        name=name,
        flavor=mlflow.pyfunc,
        run_id=run_id,
        python_model=OnnxPyfunc(),
        artifacts={ARTIFACT: str(onnx_path)},
        signature=signature(imu_len, dvl_len, example["imu"].shape[2]),
        input_example={k: np.asarray(v, dtype=np.float32) for k, v in example.items()},
        pip_requirements=requirements,  # named: inferring them loads the model in a subprocess
    )
