from .set_prediction_head import SetPredictionHead

__all__ = {
    'SetPredictionHead': SetPredictionHead,
}
