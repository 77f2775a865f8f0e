"""Diagnostic: strict sim cosine of each run's best-validated and final networks.

    OMP_NUM_THREADS=1 PYTHONPATH=src python docs/results/drum-quick-ablation/final_vs_best.py RUN_DIR...

"test": the held-out sim set of the experiment; "val": the 16 validation random rhythms.
Reads RUN_DIR/config.json and RUN_DIR/checkpoints/cnt.pt (conv policy, seed 0 rhythms).
"""
import sys, torch, numpy as np
from cntrain.core.checkpoint import read_checkpoint
from cntrain.experiments import drum as exp
from cntrain.tasks import drum as task, drum_material as material
from cntrain.core.ensemble import StackedEnsemble
torch.set_num_threads(1)
for run in sys.argv[1:]:
    import json
    cfgd = json.load(open(f"{run}/config.json"))
    tcfg = exp.DrumConfig()
    hidden = tuple(cfgd["hidden"])
    ck = read_checkpoint(f"{run}/checkpoints/cnt.pt")
    ens = StackedEnsemble(lambda: task.make_network(tcfg, hidden, "conv"), 3, "loop")
    ens.load_state_dict(ck["ensemble"])
    from cntrain.core.state import TrainState
    st = TrainState.from_dict(ck["state"])
    strokes = material.StrokeModel(duration_ms=10000)
    sim_set = material.random_rhythms(16, tcfg, exp.TEST_SEED, strokes)[0] + material.metric_patterns(16, tcfg, exp.TEST_SEED + 1, 10000)
    val_set = material.random_rhythms(16, tcfg, 2000 + 0, strokes)[0]
    def score(nets, rhythms):
        grid = material.to_grid(rhythms, 10000)
        pb = task.play(exp._PerRow(nets), grid.repeat(3, 1), tcfg)
        n = len(rhythms)
        return [round(float(np.mean([task.strict_cosine(r.onsets_ms, pb.onset_times(i*n+j), 10000) for j, r in enumerate(rhythms)])), 3) for i in range(3)]
    final = ens.networks()
    best = [ens.network(i, st.best_params) for i in range(3)]
    print(run, "best: test", score(best, sim_set), "val", score(best, val_set), "| final: test", score(final, sim_set), "val", score(final, val_set))
