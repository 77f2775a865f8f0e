"""cntrain: train neural networks from a black-box score by Collaborative Network
Training (Bretan, Oore, Sanan, Heck, AAMAS 2019).

N networks (the paper: 3) learn the same mapping; a critic scores every output, and per
input each network is pulled toward the one ranked above it, the worst past the best
(Eq. 1-3).  The critic is never differentiated: a simulator, a reward, a measurement.

Your own task in a few lines::

    import cntrain

    trainer = cntrain.CollaborativeTrainer(model=lambda: cntrain.mlp(2, [64, 64], 2),
                                           critic=critic, seed=0)
    result = trainer.fit(sample, max_steps=3000, val_inputs=x_val)
    cntrain.save_network("arm.pt", result.network)
    net = cntrain.load("arm.pt")

or, the same through a :class:`Task`::

    task = cntrain.Task("arm", sample=sample, critic=critic,
                        make_network=lambda: cntrain.mlp(2, [64, 64], 2))
    result = task.trainer(seed=0).fit(task.sample, max_steps=3000, val_inputs=task.inputs(1000, 1))

The core needs torch, numpy and tqdm only; ``pip install 'cntrain[tensorboard]'`` adds
TensorBoard logging and ``pip install 'cntrain[paper]'`` the paper's experiments
(``cntrain reproduce --help``).
"""

from ._extras import MissingExtraError
from .core import (
    BestByCritic,
    CheckpointError,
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
    save_network,
)
from .nets import mlp
from .tasks.base import Task

__version__ = "0.1.0"
"""The installed version of cntrain."""

__all__ = [
    "BestByCritic", "CheckpointError", "CollaborativeTrainer", "CriticError", "EnsembleAverage", "FitResult",
    "History", "MissingExtraError", "StackedEnsemble", "Task", "cnt_losses", "cnt_targets", "load", "mlp",
    "numpy_critic", "ranks", "save_network",
]
