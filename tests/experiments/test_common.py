import pytest

from cntrain.experiments import griewank
from cntrain.experiments.common import preset, recipe_check


def test_an_experiment_without_recipes_refuses_one() -> None:
    with pytest.raises(ValueError, match="no named recipes"):
        preset(griewank.GriewankConfig, griewank.BUDGETS, "quick", recipe="recommended")


def test_recipe_check_names_the_flag_and_the_choices() -> None:
    recipes = {"paper": {"quick": {}}, "recommended": {"quick": {}}}
    assert recipe_check("paper", recipes) == (True, "--recipe must be paper|recommended")
    assert recipe_check("best", recipes)[0] is False
