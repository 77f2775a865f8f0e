"""cntrain: train neural networks from a black-box score by Collaborative Network
Training (Bretan, Oore, Sanan, Heck, AAMAS 2019)."""

from .core import (
    BestByCritic,
    CollaborativeTrainer,
    CriticError,
    EnsembleAverage,
    FitResult,
    History,
    StackedEnsemble,
    cnt_losses,
    cnt_targets,
    load,
    numpy_critic,
    ranks,
)
from .nets import mlp

__version__ = "0.1.0"
__all__ = [
    "BestByCritic", "CollaborativeTrainer", "CriticError", "EnsembleAverage", "FitResult", "History",
    "StackedEnsemble", "cnt_losses", "cnt_targets", "load", "mlp", "numpy_critic", "ranks",
]
