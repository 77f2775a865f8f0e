import importlib.util
from pathlib import Path

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_planar_arm_example_learns() -> None:
    spec = importlib.util.spec_from_file_location("planar_arm", EXAMPLES / "planar_arm.py")
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(steps=1500) < 0.06  # arm reach 1.7; an untrained net is off by ~1
