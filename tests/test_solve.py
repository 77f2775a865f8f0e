from pathlib import Path

import numpy as np
import pytest
import torch

import cntrain
from cntrain.cli import main
from cntrain.solve import load_ik, read_targets, solve
from cntrain.tasks.kinematics import sawyer


def test_load_gives_the_inference_network(tiny_ik_run: dict) -> None:
    ck = tiny_ik_run["out"] / "checkpoints"
    for name in ("theta@16.pt", "cnt@16.pt", "cnt_best@16.pt", "phi@16.pt", "ensemble@16.pt"):
        net = cntrain.load(ck / name)
        q = net(torch.zeros(2, 3))
        assert q.shape == (2, 7) and bool((q <= sawyer().upper.float()).all())
    net, chain = load_ik(ck / "cnt@16.pt")
    assert chain.ee == "right_hand" and chain.dof == 7


def test_solve_round_trip_csv_and_npy(tiny_ik_run: dict, tmp_path: Path,
                                      capsys: pytest.CaptureFixture[str]) -> None:
    ck = tiny_ik_run["out"] / "checkpoints" / "theta@16.pt"
    targets = np.array([[0.6, 0.2, 0.5], [0.4, -0.3, 0.8], [5.0, 0.0, 0.0]])  # the last is out of reach
    (tmp_path / "t.csv").write_text("x,y,z\n" + "\n".join(",".join(map(str, r)) for r in targets) + "\n")
    np.save(tmp_path / "t.npy", targets)
    assert main(["ik", "solve", "--checkpoint", str(ck), "--targets", str(tmp_path / "t.csv"),
                 "--out", str(tmp_path / "q.csv")]) == 0
    assert "3 targets: mean FK error" in capsys.readouterr().err
    lines = (tmp_path / "q.csv").read_text().splitlines()
    assert lines[0].split(",")[:4] == ["x", "y", "z", "right_j0"] and lines[0].endswith("error_m")
    assert len(lines) == 4
    q_csv = np.array([[float(v) for v in ln.split(",")[3:10]] for ln in lines[1:]])
    err_csv = np.array([float(ln.split(",")[-1]) for ln in lines[1:]])
    assert err_csv[2] > 3.0  # reported with its error, no crash
    fk = sawyer().fk(torch.tensor(q_csv, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(np.linalg.norm(fk - targets, axis=1), err_csv, atol=1e-4)
    assert main(["ik", "solve", "--checkpoint", str(ck), "--targets", str(tmp_path / "t.npy")]) == 0
    printed = capsys.readouterr()
    assert printed.out.count("\n") == 4 and "3 targets: mean FK error" in printed.err
    q, err, _ = solve(ck, read_targets(tmp_path / "t.npy"))
    np.testing.assert_allclose(err.numpy(), err_csv, atol=1e-5)


@pytest.mark.parametrize("content, name, msg", [
    ("1,2\n", "t.csv", "rows of x,y,z"), ("a,b,c\n1,2,x\n", "t.csv", "three numbers"),
    ("1,2,3\n", "t.txt", ".csv or .npy"), ("1,2,nan\n", "t.csv", "NaN"),
])
def test_bad_targets_files(tmp_path: Path, content: str, name: str, msg: str) -> None:
    (tmp_path / name).write_text(content)
    with pytest.raises(ValueError, match=msg):
        read_targets(tmp_path / name)
    with pytest.raises(FileNotFoundError, match="--targets"):
        read_targets(tmp_path / "missing.csv")


def test_cli_errors_exit_2(tiny_ik_run: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "t.csv").write_text("0.5,0.1,0.4\n")
    ck = str(tiny_ik_run["out"] / "checkpoints" / "theta@16.pt")
    t = str(tmp_path / "t.csv")
    assert main(["ik", "solve", "--checkpoint", str(tmp_path / "none.pt"), "--targets", t]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["ik", "solve", "--checkpoint", ck, "--targets", t, "--urdf", str(tmp_path / "x.urdf"),
                 "--ee", "tip"]) == 2
    assert "URDF file" in capsys.readouterr().err
    assert main(["ik", "solve", "--checkpoint", ck, "--targets", t, "--urdf",
                 str(tiny_ik_run["out"] / "config.json"), "--ee", "tip"]) == 2
    assert "not valid XML" in capsys.readouterr().err


def test_bench_ik(tiny_ik_run: dict, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    ck = str(tiny_ik_run["out"] / "checkpoints" / "theta@16.pt")
    assert main(["bench", "ik", "--checkpoint", ck, "--n-targets", "200", "--repeats", "1"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"net_solutions_per_s", "jacobian_solutions_per_s", "speedup", "net_mean_error_cm",
            "jacobian_mean_error_cm", "fk_evals_per_s"} <= set(doc)
    assert doc["speedup"] == pytest.approx(doc["net_solutions_per_s"] / doc["jacobian_solutions_per_s"])
    assert doc["jacobian_mean_error_cm"] < 0.1 and doc["net_mean_error_cm"] > doc["jacobian_mean_error_cm"]
