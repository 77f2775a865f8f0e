"""Task-agnostic core: ranking losses, stacked ensembles, critic protocol, trainer, checkpoints."""

from .checkpoint import CheckpointError, load, read_checkpoint, save_network
from .critic import Critic, CriticError, check_scores, numpy_critic
from .ensemble import BestByCritic, EnsembleAverage, StackedEnsemble, is_fusable_mlp
from .ranking import cnt_losses, cnt_targets, rank_order, ranks
from .schedule import lr_at
from .trainer import CollaborativeTrainer, FitResult, History

__all__ = [
    "BestByCritic", "CheckpointError", "CollaborativeTrainer", "Critic", "CriticError", "EnsembleAverage",
    "FitResult", "History", "StackedEnsemble", "check_scores", "cnt_losses", "cnt_targets", "is_fusable_mlp",
    "load", "lr_at", "numpy_critic", "rank_order", "ranks", "read_checkpoint", "save_network",
]
