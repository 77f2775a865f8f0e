"""The public API documents itself: what `make docs` renders (pdoc) has a docstring everywhere."""

import dataclasses

import pytest

import cntrain
import cntrain.core

pdoc_doc = pytest.importorskip("pdoc.doc")


@pytest.mark.parametrize("module", [cntrain, cntrain.core])
def test_every_public_name_has_a_docstring(module: object) -> None:
    doc = pdoc_doc.Module(module)  # type: ignore[arg-type]
    names = set(module.__all__)  # type: ignore[attr-defined]
    members = {m.name: m for m in doc.members.values()}
    assert names <= set(members)
    assert [n for n in sorted(names) if not members[n].docstring.strip()] == []


@pytest.mark.parametrize("cls", [cntrain.FitResult, cntrain.History, cntrain.Task])
def test_result_fields_are_documented(cls: type) -> None:
    taken_from = (cls.__module__, cls.__qualname__)
    members = pdoc_doc.Class(cls.__module__, cls.__qualname__, cls, taken_from).members
    fields = [f.name for f in dataclasses.fields(cls)]
    assert fields and [f for f in fields if not members[f].docstring.strip()] == []


def test_public_methods_of_the_trainer_are_documented() -> None:
    cls = cntrain.CollaborativeTrainer
    public = [n for n, v in vars(cls).items()
              if not n.startswith("_") and (callable(v) or isinstance(v, property))]
    assert {"fit", "train_step", "validate", "save", "restore", "init_from", "kept", "config"} <= set(public)
    assert [n for n in public if not (getattr(cls, n).__doc__ or "").strip()] == []
