"""A misbehaving MLServer model: answers with a confidence outside [0, 1] and no label."""
from mlserver import MLModel
from mlserver.types import InferenceRequest, InferenceResponse, ResponseOutput


class Garbage(MLModel):
    async def load(self) -> bool:
        return True

    async def predict(self, payload: InferenceRequest) -> InferenceResponse:
        return InferenceResponse(
            model_name=self.name,
            outputs=[ResponseOutput(name="confidence", shape=[1], datatype="FP32", data=[7.5])],
        )
