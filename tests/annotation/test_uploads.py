"""Imported files are checked before use, and nothing from one is executed.

`manage.py import_dataset` is how a dataset file from elsewhere enters the
app: it refuses a file over the size limit before opening it, names the key
or dtype that is wrong, and leaves no row or file behind when it refuses.
"""

from __future__ import annotations

import ast
from pathlib import Path

import h5py
import numpy as np
import pytest
from django.core.management import CommandError, call_command

from annotation.models import BehaviourDataset
from tests.learning.test_datasets import write_d4rl

ROOT = Path(__file__).resolve().parents[2]


def _import(src: Path, name: str = "imported") -> None:
    call_command("import_dataset", str(src), env="walker", name=name)


def test_a_good_file_is_imported(db, tmp_path, settings):
    src = tmp_path / "d4rl.hdf5"
    steps = write_d4rl(src)
    _import(src)
    dataset = BehaviourDataset.objects.get(name="imported")
    assert dataset.steps_merged == steps
    assert (Path(settings.DATASETS_ROOT) / "imported.h5").is_file()


def test_a_file_over_the_size_limit_is_refused_before_it_is_opened(
    db, tmp_path, settings
):
    src = tmp_path / "big.hdf5"
    src.write_bytes(b"not even HDF5" * 100)  # opening it would fail otherwise
    settings.ALIGNDIFF_MAX_UPLOAD_BYTES = 1000
    with pytest.raises(CommandError, match="1300 bytes is more than the limit of 1000"):
        _import(src)
    assert not BehaviourDataset.objects.exists()


@pytest.mark.parametrize(
    "spoil, message",
    [
        (lambda h5: h5.__delitem__("actions"), "actions"),
        (
            lambda h5: (
                h5.__delitem__("rewards"),
                h5.create_dataset("rewards", data=np.array([b"x"] * 10)),
            ),
            "rewards",
        ),
        (
            lambda h5: (
                h5.__delitem__("observations"),
                h5.create_dataset("observations", data=np.zeros((10, 3))),
            ),
            "observations",
        ),
    ],
    ids=["missing key", "text dtype", "wrong width"],
)
def test_a_bad_file_is_refused_naming_what_is_wrong(
    db, tmp_path, settings, spoil, message
):
    src = tmp_path / "bad.hdf5"
    write_d4rl(src)
    with h5py.File(src, "r+") as h5:
        spoil(h5)
    with pytest.raises(CommandError, match=message):
        _import(src, name="bad")
    assert not BehaviourDataset.objects.exists()
    assert not (Path(settings.DATASETS_ROOT) / "bad.h5").exists()


def test_a_pickle_is_not_a_dataset(db, tmp_path):
    import pickle

    src = tmp_path / "evil.hdf5"
    src.write_bytes(pickle.dumps({"observations": [1, 2, 3]}))
    with pytest.raises(CommandError):
        _import(src, name="evil")
    assert not BehaviourDataset.objects.exists()


# Calls that run or unpickle what a file holds. torch.load is allowed only
# with weights_only=True (tensors and plain containers, no code).
_FORBIDDEN = {"eval", "exec", "pickle.load", "pickle.loads", "marshal.loads"}


def _call_name(node: ast.Call) -> str:
    func = node.func
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute) and isinstance(func.value, ast.Name):
        return f"{func.value.id}.{func.attr}"
    return ""


def test_no_code_loads_files_by_unpickling_or_evaluating_them():
    offenders = []
    for package in ("annotation", "learning", "rendering", "config"):
        for path in (ROOT / package).rglob("*.py"):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if not isinstance(node, ast.Call):
                    continue
                name = _call_name(node)
                keywords = {k.arg: k.value for k in node.keywords}
                where = f"{path.relative_to(ROOT)}:{node.lineno} {name}"
                if name in _FORBIDDEN:
                    offenders.append(where)
                elif name in ("torch.load", "np.load", "numpy.load"):
                    flag = "weights_only" if name == "torch.load" else "allow_pickle"
                    value = keywords.get(flag)
                    safe = isinstance(value, ast.Constant) and value.value is (
                        name == "torch.load"
                    )
                    if name != "torch.load" and value is None:
                        safe = True  # numpy refuses pickles by default
                    if not safe:
                        offenders.append(f"{where} without a safe {flag}")
    assert offenders == []
