"""bench/paired_bootstrap.py: the category-mean AUROC against scikit-learn, and the paired interval."""

from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import paired_bootstrap  # noqa: E402

FIELDS = ["object_id", "category", "split", "part", "anomaly_type", "severity", "label", "score", "steps"]


def _write(run: Path, rows: list[dict]) -> Path:
    run.mkdir(parents=True)
    with open(run / "scores.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    return run


def _rows(scores: np.ndarray, labels: np.ndarray, categories: list[str]) -> list[dict]:
    """Two parts per object: object i has parts 2i and 2i + 1."""
    return [
        {
            "object_id": f"o{i // 2}",
            "category": categories[i // 2],
            "split": "test_seen",
            "part": f"link_{i % 2}",
            "anomaly_type": "jammed" if labels[i] else "",
            "severity": "",
            "label": int(labels[i]),
            "score": float(scores[i]),
            "steps": 3,
        }
        for i in range(len(scores))
    ]


def test_category_mean_auroc_and_the_paired_interval(tmp_path, capsys):
    rng = np.random.default_rng(0)
    objects = 40
    categories = ["Door" if i % 2 else "Table" for i in range(objects)]
    labels = np.zeros(2 * objects, int)
    labels[0::2] = rng.random(objects) < 0.5  # about half the objects have an anomalous first part
    noisy = labels + rng.normal(0, 1.0, labels.shape)
    a = paired_bootstrap.load_scores(_write(tmp_path / "a", _rows(noisy, labels, categories)))
    want = np.mean(
        [
            roc_auc_score(
                [labels[i] for i in range(2 * objects) if categories[i // 2] == c],
                [noisy[i] for i in range(2 * objects) if categories[i // 2] == c],
            )
            for c in ("Door", "Table")
        ]
    )
    assert paired_bootstrap.split_auroc([r for rows in a.values() for r in rows]) == pytest.approx(100 * want)

    # The same scores again: no difference in any resample. Perfect scores: B is 100 and the whole
    # interval lies above zero.
    same = paired_bootstrap.compare(a, a, resamples=50)["test_seen"]
    assert same["objects"] == objects and same["difference"] == same["low"] == same["high"] == 0.0
    b = paired_bootstrap.load_scores(_write(tmp_path / "b", _rows(labels.astype(float), labels, categories)))
    better = paired_bootstrap.compare(a, b, resamples=200)["test_seen"]
    assert better["b"] == 100.0 and better["difference"] == pytest.approx(100.0 - 100 * want)
    assert 0.0 < better["low"] <= better["difference"] <= better["high"]

    # The CLI prints it; a folder without scores.csv is refused naming the file.
    assert paired_bootstrap.main([str(tmp_path / "a"), str(tmp_path / "b"), "--resamples", "20"]) == 0
    assert "test_seen (40 objects)" in capsys.readouterr().out
    assert paired_bootstrap.main([str(tmp_path / "a"), str(tmp_path / "none")]) == 2
    assert "none/scores.csv: no scores.csv" in capsys.readouterr().err
