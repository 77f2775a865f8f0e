from pathlib import Path

import numpy as np
import pytest
import torch

import cntrain
from cntrain.baselines.jacobian_ik import REFINE_ITERATIONS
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
    assert main(["bench", "ik", "--checkpoint", ck, "--n-targets", "200", "--repeats", "1",
                 "--refine-iterations", "1,5"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert {"net_solutions_per_s", "jacobian_solutions_per_s", "speedup", "net_mean_error_cm",
            "jacobian_mean_error_cm", "fk_evals_per_s", "refined"} <= set(doc)
    assert doc["speedup"] == pytest.approx(doc["net_solutions_per_s"] / doc["jacobian_solutions_per_s"])
    assert doc["jacobian_mean_error_cm"] < 0.1 and doc["net_mean_error_cm"] > doc["jacobian_mean_error_cm"]
    rows = doc["refined"]
    assert [r["iterations"] for r in rows] == [1, 5, REFINE_ITERATIONS]
    assert sum(r["default"] for r in rows) == 1
    for r in rows:
        assert {"solutions_per_s", "mean_error_cm", "max_error_cm", "within_1mm", "fallbacks",
                "speedup_vs_jacobian"} <= set(r)
        assert r["within_1mm"] == 1.0 and r["max_error_cm"] < 0.1 and 0 <= r["fallbacks"] <= 200
        rate = r["solutions_per_s"] / doc["jacobian_solutions_per_s"]
        assert r["speedup_vs_jacobian"] == pytest.approx(rate)
    assert rows[0]["fallbacks"] >= rows[1]["fallbacks"]  # more iterations, fewer fallbacks
    assert main(["bench", "ik", "--checkpoint", ck, "--refine-iterations", "1,x"]) == 2
    assert "--refine-iterations" in capsys.readouterr().err


def test_solve_refine_csv_flags_every_answer(tiny_ik_run: dict, tmp_path: Path,
                                             capsys: pytest.CaptureFixture[str]) -> None:
    ck = str(tiny_ik_run["out"] / "checkpoints" / "cnt_best@16.pt")  # BestByCritic's answer as the seed
    chain = sawyer()
    reachable = chain.fk(chain.sample(20, torch.Generator().manual_seed(4), torch.float64)).numpy()
    targets = np.vstack([reachable, [[3.0, 0.0, 0.0]]])  # the last is out of reach
    np.save(tmp_path / "t.npy", targets)
    args = ["ik", "solve", "--checkpoint", ck, "--targets", str(tmp_path / "t.npy"), "--refine"]
    assert main([*args, "--iterations", "3", "--out", str(tmp_path / "q.csv")]) == 0
    err_line = capsys.readouterr().err
    assert "21 targets, 3 Jacobian iterations" in err_line and "1 not within 1 mm" in err_line
    lines = (tmp_path / "q.csv").read_text().splitlines()
    assert lines[0].endswith("error_m,within_tolerance,fell_back") and len(lines) == 22
    rows = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    q, err, within, fell = rows[:, 3:10], rows[:, 10], rows[:, 11], rows[:, 12]
    fk = chain.fk(torch.tensor(q, dtype=torch.float64)).numpy()
    np.testing.assert_allclose(np.linalg.norm(fk - targets, axis=1), err, atol=1e-5)
    assert (within[:20] == 1).all() and within[20] == 0 and fell[20] == 1 and err[20] > 1.5
    assert ((err < 1e-3) == (within == 1)).all()  # no answer beyond 1 mm without the flag
    assert main([*args, "--iterations", "-1"]) == 2
    assert "--iterations must be >= 0" in capsys.readouterr().err
    assert main(["ik", "solve", "--checkpoint", ck, "--targets", str(tmp_path / "t.npy"),
                 "--iterations", "3"]) == 2
    assert "need --refine" in capsys.readouterr().err
