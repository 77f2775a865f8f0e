import dataclasses
import json

import pytest

from cntrain.experiments import common, griewank
from cntrain.experiments.common import explore_checks, preset, recipe_check


def test_an_experiment_without_recipes_refuses_one() -> None:
    with pytest.raises(ValueError, match="no named recipes"):
        preset(griewank.GriewankConfig, griewank.BUDGETS, "quick", recipe="recommended")


def test_recipe_check_names_the_flag_and_the_choices() -> None:
    recipes = {"paper": {"quick": {}}, "recommended": {"quick": {}}}
    assert recipe_check("paper", recipes) == (True, "--recipe must be paper|recommended")
    assert recipe_check("best", recipes)[0] is False


def test_machine_names_the_cpu_its_simd_level_and_versions() -> None:
    import torch

    info = common.machine()
    assert info["cpu_capability"] == torch.backends.cpu.get_cpu_capability() and info["cpu"]
    assert info["torch"] == torch.__version__ and info["torch_threads"] >= 1
    json.dumps(info)  # plain data: it goes into results.json


def test_explore_checks_need_noise_for_more_than_one_draw() -> None:
    assert all(ok for ok, _ in explore_checks(0.0, 1)) and all(ok for ok, _ in explore_checks(0.3, 4))
    for sigma, samples, flag in [(-0.1, 1, "--explore-sigma"), (0.0, 2, "--explore-samples"),
                                 (0.3, 0, "--explore-samples")]:
        failed = [msg for ok, msg in explore_checks(sigma, samples) if not ok]
        assert len(failed) == 1 and failed[0].startswith(flag)


@pytest.mark.parametrize("name, cls, out", [("griewank", "GriewankConfig", "runs/griewank"),
                                            ("fk", "FKConfig", "runs/fk"), ("ik", "IKConfig", "runs/ik")])
def test_kinematics_and_griewank_configs_share_the_run_options(name: str, cls: str, out: str) -> None:
    import dataclasses
    import importlib
    from pathlib import Path

    module = importlib.import_module(f"cntrain.experiments.{name}")
    config = getattr(module, cls)
    assert issubclass(config, common.RunOptions) and len(dataclasses.fields(config)) <= 30  # issue 27
    assert config().out == Path(out) and module.config_for("quick").budget == "quick"
    assert module.config_for("quick", resume=True).resume  # every one of them can --resume


def test_seed_check_bounds_every_seed_of_the_run() -> None:
    assert common.seed_check(0)[0] and common.seed_check(2**32 - 2, 2)[0]
    for seed, count in [(-1, 1), (2**32 - 1, 2), (True, 1)]:
        ok, msg = common.seed_check(seed, count)  # type: ignore[arg-type]
        assert not ok and msg.startswith("--seed must be")


def test_resume_may_change_only_quiet_and_needs_a_checkpoint(tmp_path) -> None:
    cfg = griewank.config_for("quick", out=tmp_path / "run")
    common.prepare_out(cfg.out, False, False)
    common.write_json(cfg.out / "config.json", cfg)
    again = griewank.config_for("quick", out=tmp_path / "run", resume=True, quiet=True)
    with pytest.raises(ValueError, match="nothing to resume .* no checkpoints/"):
        common.prepare_out(again.out, False, True, dataclasses.asdict(again))
    (cfg.out / "checkpoints").mkdir()
    (cfg.out / "checkpoints" / "cnt_seed0.pt").write_bytes(b"")
    assert common.prepare_out(again.out, False, True, dataclasses.asdict(again)) is False
    changed = griewank.config_for("quick", out=tmp_path / "run", resume=True, seeds=2)
    with pytest.raises(ValueError, match=r"--seeds \(was 1, now 2\)"):
        common.prepare_out(changed.out, False, True, dataclasses.asdict(changed))
