from pathlib import Path

import pytest
import torch

from cntrain.tasks.kinematics import SAWYER_NEUTRAL, KinematicChain, load_chain, sawyer, sawyer_urdf_text

# Test vectors of ../shared/reference/sawyer.md (pytorch-kinematics 0.10.0, float64): q -> right_hand xyz (m).
VECTORS = [
    ([0.0] * 7, (1.0155, 0.1603, 0.3170)),
    (list(SAWYER_NEUTRAL), (0.449598, 0.160300, 0.215754)),
    ([0.5, -0.5, 0.5, -0.5, 0.5, -0.5, 0.5], (0.592098, 0.268879, 0.938811)),
]

TWO_LINK = """<robot name="arm">
  <link name="a"/><link name="b"/><link name="c"/><link name="tip"/><link name="side"/>
  <joint name="j1" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 1 0"/>
    <origin xyz="0 0 0.5" rpy="0.1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="b"/><child link="c"/><axis xyz="1 1 0"/>
    <origin xyz="0.3 0 0" rpy="0 0.2 0.3"/><limit lower="0" upper="0.4" effort="1" velocity="1"/></joint>
  <joint name="j3" type="continuous"><parent link="c"/><child link="tip"/><axis xyz="0 0 -1"/>
    <origin xyz="0 0.2 0" rpy="0 0 0"/></joint>
  <joint name="js" type="fixed"><parent link="b"/><child link="side"/></joint>
</robot>"""


@pytest.mark.parametrize("q, xyz", VECTORS)
def test_sawyer_test_vectors(q: list[float], xyz: tuple[float, ...]) -> None:
    chain = sawyer()
    qt = torch.tensor([q], dtype=torch.float64)
    torch.testing.assert_close(chain.fk(qt)[0], torch.tensor(xyz, dtype=torch.float64), atol=1e-4, rtol=0)
    torch.testing.assert_close(chain.fk_pk(qt)[0], torch.tensor(xyz, dtype=torch.float64), atol=1e-4, rtol=0)


def test_sawyer_facts() -> None:
    chain = sawyer()
    assert chain.dof == 7 and chain.root == "base" and chain.joint_names[0] == "right_j0"
    assert chain.lower[1].item() == pytest.approx(-3.8095) and chain.upper[6].item() == pytest.approx(4.7124)
    assert chain.neutral.tolist() == list(SAWYER_NEUTRAL)


@pytest.mark.parametrize("chain", [sawyer(), KinematicChain(TWO_LINK, "tip")], ids=["sawyer", "mixed"])
def test_hand_fk_equals_pytorch_kinematics(chain: KinematicChain) -> None:
    q = chain.sample(2000, torch.Generator().manual_seed(3), torch.float64)
    assert float((chain.fk(q) - chain.fk_pk(q)).norm(dim=-1).max()) < 1e-6


def test_fk_batch_shapes_and_gradient() -> None:
    chain = sawyer()
    q = chain.sample(6, torch.Generator().manual_seed(0)).reshape(2, 3, 7).requires_grad_()
    x = chain.fk(q)
    assert x.shape == (2, 3, 3)
    x.sum().backward()
    assert q.grad is not None and bool(torch.isfinite(q.grad).all()) and float(q.grad.abs().sum()) > 0
    with pytest.raises(ValueError, match="7 values"):
        chain.fk(torch.zeros(4, 6))


def test_samples_within_limits() -> None:
    chain = sawyer()
    q = chain.sample(5000, torch.Generator().manual_seed(1), torch.float64)
    assert bool((q >= chain.lower).all() and (q <= chain.upper).all())
    assert float(q[:, 1].min()) < -3.5 and float(q[:, 1].max()) > 2.0


def test_chain_round_trips_through_dict() -> None:
    chain = KinematicChain.from_dict(sawyer().to_dict())
    q = torch.tensor([VECTORS[2][0]], dtype=torch.float64)
    torch.testing.assert_close(chain.fk(q), sawyer().fk(q))


def test_other_urdf_from_file(tmp_path: Path) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(TWO_LINK)
    chain = load_chain(path, "tip")
    assert chain.joint_names == ["j1", "j2", "j3"] and chain.prismatic == [False, True, False]
    assert load_chain(None, None).dof == 7
    assert load_chain(None, "right_l3").dof == 4  # a shorter chain of the shipped model


@pytest.mark.parametrize("text, ee, msg", [
    ("<robot><link name='a'/>", "a", "not valid XML"),
    ("<model/>", "a", "expected <robot>"),
    (TWO_LINK, "hand", "no link 'hand'"),
    (TWO_LINK.replace('<child link="side"/>', '<child link="tip"/>'), "tip", "two parent joints"),
    (TWO_LINK.replace('type="prismatic"', 'type="floating"'), "tip", "type 'floating'"),
    (TWO_LINK.replace('<limit lower="0" upper="0.4" effort="1" velocity="1"/>', ""), "tip", "needs <limit"),
    (TWO_LINK.replace('<child link="c"/>', '<child link="nowhere"/>'), "tip", "not defined"),
    (TWO_LINK, "a", "no movable joint"),
    (TWO_LINK.replace('xyz="0 0 0.5"', 'xyz="0 0.5"'), "tip", "3 numbers"),
])
def test_bad_urdf_gives_clear_errors(text: str, ee: str, msg: str) -> None:
    with pytest.raises(ValueError, match=msg):
        KinematicChain(text, ee)


def test_loop_is_not_serial() -> None:
    loop = """<robot name="l"><link name="a"/><link name="b"/>
      <joint name="x" type="revolute"><parent link="a"/><child link="b"/><limit lower="-1" upper="1"/></joint>
      <joint name="y" type="revolute"><parent link="b"/><child link="a"/><limit lower="-1" upper="1"/></joint>
    </robot>"""
    with pytest.raises(ValueError, match="loop"):
        KinematicChain(loop, "b")


def test_missing_file_and_missing_ee(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="--urdf"):
        load_chain(tmp_path / "none.urdf", "tip")
    with pytest.raises(ValueError, match="--ee"):
        load_chain(tmp_path / "none.urdf", None)


def test_shipped_urdf_is_package_data() -> None:
    text = sawyer_urdf_text()
    assert "sawyer_base.urdf.xacro" in text and text.count("<joint") == 9


def test_pytorch_kinematics_parse_error_is_a_value_error() -> None:
    chain = KinematicChain(TWO_LINK.replace(' effort="1" velocity="1"', ""), "tip")
    with pytest.raises(ValueError, match="pytorch-kinematics cannot read"):
        chain.pk_chain()
