"""Online recognition and prediction: onset, phase speed, intent, conditioning (DESIGN.md sections 4-5)."""

from torchmotion.online.config import OnlineConfig
from torchmotion.online.live import LiveMotionPredictor
from torchmotion.online.predictor import MotionPredictor
from torchmotion.online.state import PredictorState, StepOutput, stack_outputs
from torchmotion.online.tables import ModelTables

__all__ = ["LiveMotionPredictor", "ModelTables", "MotionPredictor", "OnlineConfig", "PredictorState", "StepOutput",
           "stack_outputs"]
