"""Shipped files are found from the source tree; the default checkpoint resolution."""

from __future__ import annotations

from intent_decision import resources


def test_package_file_finds_source_tree_files():
    assert resources.package_file("config/demo.yaml").is_file()
    assert resources.package_file("results/paper_table2.csv").is_file()


def test_default_checkpoint_prefers_plain_then_lowest_seed(tmp_path, monkeypatch):
    folder = tmp_path / "checkpoints" / "straight_road"
    folder.mkdir(parents=True)
    monkeypatch.setattr(resources, "SOURCE_ROOT", tmp_path)
    assert resources.default_checkpoint("straight_road").name == "ours.pt"  # nothing shipped
    for name in ("ours_seed3.pt", "ours_seed2.pt", "ours_seedx.pt", "sb3_ppo_seed1.zip"):
        (folder / name).write_bytes(b"")
    assert resources.default_checkpoint("straight_road").name == "ours_seed2.pt"
    assert resources.default_checkpoint("straight_road", "sb3_ppo").name == "sb3_ppo_seed1.zip"
    (folder / "ours.pt").write_bytes(b"")
    assert resources.default_checkpoint("straight_road").name == "ours.pt"
