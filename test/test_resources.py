"""Shipped files are found from the source tree; the default checkpoint resolution."""

from __future__ import annotations

from intent_decision import resources


def test_package_file_finds_source_tree_files():
    assert resources.package_file("config/demo.yaml").is_file()
    assert resources.package_file("results/paper_table2.csv").is_file()


def test_default_checkpoint_prefers_plain_then_lowest_seed(tmp_path, monkeypatch):
    """Within a method: ``<method>.pt`` first, else the lowest seed; without a method, the
    scenario's shipped planner's (``methods.shipped_checkpoint_method``)."""
    from intent_decision.methods import shipped_checkpoint_method

    folder = tmp_path / "checkpoints" / "roundabout"
    folder.mkdir(parents=True)
    monkeypatch.setattr(resources, "SOURCE_ROOT", tmp_path)
    assert resources.default_checkpoint("roundabout", "ours").name == "ours.pt"  # none shipped
    for name in ("ours_seed3.pt", "ours_seed2.pt", "ours_seedx.pt", "sb3_ppo_seed1.zip"):
        (folder / name).write_bytes(b"")
    assert resources.default_checkpoint("roundabout", "ours").name == "ours_seed2.pt"
    assert resources.default_checkpoint("roundabout", "sb3_ppo").name == "sb3_ppo_seed1.zip"
    (folder / "ours.pt").write_bytes(b"")
    assert resources.default_checkpoint("roundabout", "ours").name == "ours.pt"
    shipped = shipped_checkpoint_method("roundabout")
    assert resources.default_checkpoint("roundabout").name.startswith(f"{shipped}.")
