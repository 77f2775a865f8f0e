import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    # Tiny networks run fastest on one thread, and a busy second core cannot slow us down.
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def tiny_ik_run(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """One tiny `reproduce ik` run (a few seconds), shared by experiment, solve and bench tests."""
    from cntrain.experiments import ik

    out = tmp_path_factory.mktemp("ik") / "run"
    cfg = ik.config_for("quick", out=out, sizes=(16,), depth=2, max_steps=120, baseline_steps=60,
                        ensemble_steps=20, ensemble_parts=2, eval_every=40, n_val=100, n_test=300,
                        n_paper_test=50, jacobian_retries=2, jacobian_iterations=30, quiet=True)
    return {"out": out, "results": ik.run(cfg)}
