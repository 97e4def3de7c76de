"""A small custom MLServer model: is an RGB image (UINT8 [1,H,W,3]) bright or dark?
label = "bright" if the mean pixel / 255 > 0.35 else "dark"; confidence = the mean itself."""
import numpy as np
from mlserver import MLModel
from mlserver.codecs import NumpyCodec
from mlserver.types import InferenceRequest, InferenceResponse, ResponseOutput


class Brightness(MLModel):
    async def load(self) -> bool:
        return True

    async def predict(self, payload: InferenceRequest) -> InferenceResponse:
        arr = NumpyCodec.decode_input(payload.inputs[0]).astype(np.float64)
        mean = float(arr.mean() / 255.0)
        label = "bright" if mean > 0.35 else "dark"
        return InferenceResponse(
            model_name=self.name,
            outputs=[
                ResponseOutput(name="label", shape=[1], datatype="BYTES", data=[label]),
                ResponseOutput(name="confidence", shape=[1], datatype="FP32", data=[mean]),
            ],
        )
