# Fraction of training windows on which the three freshly initialised networks tie (seed 0, 2048 windows).
import torch
from cntrain.core.ensemble import StackedEnsemble
from cntrain.tasks import drum, drum_material as dm
from cntrain.tasks.drum_plant import DrumConfig
torch.set_num_threads(1)
cfg = DrumConfig()
x = dm.training_windows(512, cfg, seed=1000)[torch.randperm(25600, generator=torch.Generator().manual_seed(0))[:2048]]
for net in ("conv", "mlp"):
    hidden = (48, 48) if net == "conv" else (256, 256)
    torch.manual_seed(0)
    y = StackedEnsemble(lambda: drum.make_network(cfg, hidden, net), 3, "loop")(x).detach()
    for kind in ("plain", "wide", "soft", "dense"):
        s = drum.make_critic(cfg, kind)(x, y)
        tie = ((s.max(0).values - s.min(0).values) == 0).float().mean().item()
        nonempty = x[:, 2:22].sum(1) > 0
        tie_ne = ((s.max(0).values - s.min(0).values)[nonempty] == 0).float().mean().item()
        print(f"| {net} | {kind} | {tie:.3f} | {tie_ne:.3f} |")
