"""The feedback export: one row per (pair, worker), three formats, and the
loader in learning.labels.feedback that reads them back."""

from __future__ import annotations

import csv
import json

import h5py
import numpy as np
import pytest

from annotation import export, services
from annotation.models import Label
from learning.labels import feedback
from tests.annotation.test_quality import (
    SPEED,
    TORSO,
    make_fixed_study,
    write_behaviour_file,
)


@pytest.fixture
def fixed(db, tmp_path):
    study, workers = make_fixed_study()
    behaviour = write_behaviour_file(study.dataset, tmp_path / "walker.h5")
    return study, workers, behaviour


def test_every_worker_keeps_a_row_with_labels_relative_to_the_first_segment(fixed):
    study, workers, _ = fixed
    rows = export.feedback_rows(study=study)
    assert len(rows) == 12
    assert list(rows[0]) == export.feedback_columns(study=study)
    on_pair_0 = [r for r in rows if r["pair_index"] == 0]
    assert sorted(r["participation_id"] for r in on_pair_0) == sorted(
        w.pk for w in workers
    )
    for row in rows:
        k = [w.pk for w in workers].index(row["participation_id"])
        expected = SPEED[row["pair_index"]][k]
        assert row["label_speed"] == {1: "first", 0: "equal", -1: "second"}[expected]
        assert row["y_speed"] == {1: [1, 0], 0: [0.5, 0.5], -1: [0, 1]}[expected]
        assert row["label_torso_height"] == "first"
        # What was clicked agrees with the side the first segment was on.
        if row["label_speed"] != "equal":
            first_side = row["first_shown_on"]
            other = {"left": "right", "right": "left"}[first_side]
            clicked = first_side if row["label_speed"] == "first" else other
            assert row["clicked_speed"] == clicked
        assert row["start2"] - row["start1"] == 100
        assert row["segment_length"] == 100 and row["time_on_task_ms"] == 5000
        assert row["submitted_at"] and row["served_at"]
        assert not row["excluded"] and not row["is_gold"]


def test_excluding_a_worker_changes_the_export_unless_asked(fixed, tmp_path):
    study, (w1, w2, w3), _ = fixed
    services.worker_set_excluded(participation=w3, excluded=True, reason="slow")
    rows = export.feedback_rows(study=study)
    assert len(rows) == 8 and w3.pk not in {r["participation_id"] for r in rows}
    everyone = export.feedback_rows(study=study, include_excluded=True)
    assert len(everyone) == 12
    assert {r["participation_id"] for r in everyone if r["excluded"]} == {w3.pk}

    path = tmp_path / "out.jsonl"
    assert export.feedback_export(study=study, path=path, fmt="jsonl") == 8
    assert (
        export.feedback_export(
            study=study, path=path, fmt="jsonl", include_excluded=True
        )
        == 12
    )


def test_hdf5_round_trip_in_the_authors_layout(fixed, tmp_path):
    study, workers, behaviour = fixed
    path = tmp_path / "feedback.h5"
    assert export.feedback_export(study=study, path=path, fmt="h5") == 12
    assert not list(tmp_path.glob(".*.tmp"))  # the temporary file was renamed

    # What the authors' train_attr_func.py reads.
    with h5py.File(path, "r") as h5:
        assert {"pref", "obs1", "obs2"} <= set(h5)
        assert h5["pref"].shape == (12, 2) and h5["obs1"].shape == (12, 100, 24)
        assert "obs1 stronger" in h5.attrs["pref_convention"]

    data = feedback.load_feedback_h5(path)
    assert data.attributes == ("speed", "torso_height")
    assert len(data) == 12 and data.segment_length == 100
    rows = export.feedback_rows(study=study)
    for i, row in enumerate(rows):
        k = [w.pk for w in workers].index(row["participation_id"])
        # This project's sign: +1 when obs1 (the first segment) is stronger.
        assert data.labels[i, 0] == SPEED[row["pair_index"]][k]
        assert data.labels[i, 1] == TORSO
        s1, s2 = row["start1"], row["start2"]
        assert (data.start1[i], data.start2[i]) == (s1, s2)
        np.testing.assert_array_equal(
            data.obs1[i], behaviour.observations[s1 : s1 + 100]
        )
        np.testing.assert_array_equal(
            data.obs2[i], behaviour.observations[s2 : s2 + 100]
        )
        np.testing.assert_array_equal(data.act1[i], behaviour.actions[s1 : s1 + 100])
    # The paper's y and the authors' (pref + 1) / 2 target say the same.
    np.testing.assert_allclose(data.y[..., 1], (data.pref + 1) / 2)
    np.testing.assert_array_equal(
        data.participation_id, [r["participation_id"] for r in rows]
    )
    assert data.metadata["study"] == study.code and data.metadata["env"] == "walker"


def test_jsonl_round_trip_matches_the_hdf5(fixed, tmp_path):
    study, _, behaviour = fixed
    export.feedback_export(study=study, path=tmp_path / "f.h5", fmt="h5")
    export.feedback_export(study=study, path=tmp_path / "f.jsonl", fmt="jsonl")
    h5 = feedback.load_feedback_h5(tmp_path / "f.h5")
    from_file = feedback.load_feedback_jsonl(
        tmp_path / "f.jsonl", behaviour=study.dataset.file_path
    )
    in_memory = feedback.load_feedback_jsonl(tmp_path / "f.jsonl", behaviour=behaviour)
    for data in (from_file, in_memory):
        assert data.attributes == h5.attributes
        np.testing.assert_array_equal(data.pref, h5.pref)
        np.testing.assert_array_equal(data.obs1, h5.obs1)
        np.testing.assert_array_equal(data.obs2, h5.obs2)
        np.testing.assert_array_equal(data.act2, h5.act2)
        np.testing.assert_array_equal(data.is_gold, h5.is_gold)
    no_obs = feedback.load_feedback_jsonl(tmp_path / "f.jsonl")
    assert no_obs.obs1 is None and len(no_obs.rows) == 12
    assert no_obs.rows[0]["worker_username"].startswith("w1-")


def test_csv_has_one_row_per_label_set_and_plain_values(fixed, tmp_path):
    study, _, _ = fixed
    path = tmp_path / "f.csv"
    export.feedback_export(study=study, path=path, fmt="csv")
    with open(path, newline="") as handle:
        reader = csv.DictReader(handle)
        assert reader.fieldnames == export.feedback_columns(study=study)
        rows = list(reader)
    assert len(rows) == 12
    assert {r["label_speed"] for r in rows} == {"first", "equal", "second"}
    assert {json.loads(r["y_speed"])[0] for r in rows} == {0, 0.5, 1}
    assert {r["is_gold"] for r in rows} == {"false"}


def test_an_empty_study_exports_empty_files(db, tmp_path):
    from tests.annotation.factories import make_study

    study = make_study(n_pairs=2)
    write_behaviour_file(study.dataset, tmp_path / "walker.h5")
    assert export.feedback_export(study=study, path=tmp_path / "e.h5", fmt="h5") == 0
    data = feedback.load_feedback_h5(tmp_path / "e.h5")
    assert data.pref.shape == (0, 2) and data.obs1.shape == (0, 100, 24)
    export.feedback_export(study=study, path=tmp_path / "e.csv", fmt="csv")
    header = (tmp_path / "e.csv").read_text().splitlines()
    assert header == [",".join(export.feedback_columns(study=study))]


def test_export_refuses_what_it_cannot_write(fixed, tmp_path):
    study, _, _ = fixed
    with pytest.raises(export.ExportError, match="unknown export format"):
        export.feedback_export(study=study, path=tmp_path / "x", fmt="xlsx")
    study.dataset.path = str(tmp_path / "gone.h5")
    study.dataset.save()
    with pytest.raises(feedback.FeedbackFileError, match="gone.h5.*not found"):
        export.feedback_export(study=study, path=tmp_path / "x.h5", fmt="h5")
    assert not (tmp_path / "x.h5").exists()
    # A stored label set lacking an attribute is named.
    Label.objects.filter(attribute="torso_height").first().delete()
    with pytest.raises(export.ExportError, match="no 'torso_height' label"):
        export.feedback_arrays(
            study=study, rows=export.feedback_rows(study=study), with_segments=False
        )


def test_loader_errors_name_the_file_and_the_key(fixed, tmp_path):
    study, _, _ = fixed
    path = tmp_path / "f.h5"
    export.feedback_export(study=study, path=path, fmt="h5")
    with h5py.File(path, "a") as h5:
        del h5["obs2"]
    with pytest.raises(feedback.FeedbackFileError) as error:
        feedback.load_feedback_h5(path)
    assert error.value.key == "obs2" and str(path) in str(error.value)

    export.feedback_export(study=study, path=path, fmt="h5")
    with h5py.File(path, "a") as h5:
        pref = h5["pref"][()]
        pref[3, 1] = 2
        h5["pref"][...] = pref
    with pytest.raises(feedback.FeedbackFileError, match=r"\[pref\].*row 3"):
        feedback.load_feedback_h5(path)

    with pytest.raises(feedback.FeedbackFileError, match="not found"):
        feedback.load_feedback_h5(tmp_path / "missing.h5")

    lines = tmp_path / "f.jsonl"
    export.feedback_export(study=study, path=lines, fmt="jsonl")
    rows = [json.loads(line) for line in lines.read_text().splitlines()]
    rows[1]["label_speed"] = "left"
    lines.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    with pytest.raises(feedback.FeedbackFileError, match=r"line 2 label_speed.*first"):
        feedback.load_feedback_jsonl(lines)

    rows[1]["label_speed"] = "first"
    rows[1]["start1"] = 5000
    lines.write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    with pytest.raises(feedback.FeedbackFileError, match=r"\[start1\].*1200 steps"):
        feedback.load_feedback_jsonl(lines, behaviour=study.dataset.file_path)
