"""The output rule on the commands that gained it: ``map align``, ``localize --out``, and
``--record`` on ``localize``, ``navigate`` and ``joyunit drive``. An existing output is refused
(exit status 2, the file byte-identical), ``--force`` replaces it, and a run that fails leaves
the old file untouched and no temporary file behind."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from click.testing import CliRunner, Result
from sim_maps import posed_route_map, write_sim_config

from robotstack.cli.joyunit import joyunit
from robotstack.cli.localize import localize
from robotstack.cli.map import map_group
from robotstack.cli.navigate import navigate
from robotstack.drivers.joyunit.virtual import unique_channel

pytestmark = pytest.mark.slow  # renders and localizes a few real frames
ROUTE = "quick"
OLD = b"the user's file, not an output of this run\n"


@pytest.fixture(scope="module")
def map_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    directory = tmp_path_factory.mktemp("output-rule-maps")
    posed_route_map(directory / "map1.map", route_name=ROUTE, length_m=2.0)
    posed_route_map(directory / "map2.map", route_name=ROUTE, length_m=2.0, spacing_m=0.5)
    return directory


def listing(folder: Path) -> dict[str, bytes]:
    """Every file in ``folder`` (hidden temporaries included) → its bytes."""
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def run_localize(map_path: Path, out: Path, *extra: str) -> Result:
    return CliRunner().invoke(
        localize,
        [
            *("--map", f"map1={map_path}"),
            *("--source", f"sim:office?condition=1&route={ROUTE}&fps=5"),
            *("--out", str(out), "--frames", "0:3", *extra),
        ],
    )


def test_localize_out_is_refused_replaced_with_force_and_kept_on_failure(
    map_dir: Path, tmp_path: Path
) -> None:
    out = tmp_path / "out"
    first = run_localize(map_dir / "map1.map", out)
    assert first.exit_code == 0, first.output
    assert sorted(listing(out)) == ["map1.tum", "status.csv"]
    (out / "map1.tum").write_bytes(OLD)  # the user's edited file
    before = listing(out)

    refused = run_localize(map_dir / "map1.map", out)
    assert refused.exit_code == 2, refused.output
    assert "--out" in refused.output and "exists; pass --force" in refused.output
    assert listing(out) == before

    broken = tmp_path / "broken.map"
    broken.write_bytes(b"not a map")
    failed = run_localize(broken, out, "--force")
    assert failed.exit_code != 0 and failed.exception is not None
    assert listing(out) == before  # nothing new, nothing mixed: status.csv not rewritten

    forced = run_localize(map_dir / "map1.map", out, "--force")
    assert forced.exit_code == 0, forced.output
    assert sorted(listing(out)) == ["map1.tum", "status.csv"]
    assert (out / "map1.tum").read_bytes() != OLD


def test_localize_record_is_refused_replaced_with_force_and_kept_on_failure(
    map_dir: Path, tmp_path: Path
) -> None:
    record = tmp_path / "run.mcap"
    record.write_bytes(OLD)
    refused = run_localize(map_dir / "map1.map", tmp_path / "a", "--record", str(record))
    assert refused.exit_code == 2 and "--record" in refused.output, refused.output
    assert not (tmp_path / "a").exists()  # refused before anything was written

    broken = tmp_path / "broken.map"
    broken.write_bytes(b"not a map")
    failed = run_localize(broken, tmp_path / "b", "--record", str(record), "--force")
    assert failed.exit_code != 0
    assert record.read_bytes() == OLD  # the recorder never opened: no empty MCAP in its place
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.map", "run.mcap"]

    forced = run_localize(map_dir / "map1.map", tmp_path / "c", "--record", str(record), "--force")
    assert forced.exit_code == 0, forced.output
    assert record.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_navigate_record_is_refused_and_kept_when_the_runtime_cannot_start(
    map_dir: Path, tmp_path: Path
) -> None:
    record = tmp_path / "run.mcap"
    record.write_bytes(OLD)
    config = write_sim_config(map_dir, route=ROUTE, name="sim-output-rule")
    refused = CliRunner().invoke(navigate, ["--config", str(config), "--record", str(record)])
    assert refused.exit_code == 2 and "--record" in refused.output, refused.output
    assert record.read_bytes() == OLD

    tum_dir = tmp_path / "tum"
    tum_dir.mkdir()
    (tum_dir / "map1.tum").write_bytes(OLD)
    refused = CliRunner().invoke(navigate, ["--config", str(config), "--tum", str(tum_dir)])
    assert refused.exit_code == 2 and "--tum (map1.tum)" in refused.output, refused.output
    assert listing(tum_dir) == {"map1.tum": OLD}
    (tum_dir / "map1.tum").unlink()
    tum_dir.rmdir()

    broken = tmp_path / "broken.toml"  # its map1.map, relative to it, does not exist
    broken.write_text(config.read_text())
    failed = CliRunner().invoke(
        navigate, ["--config", str(broken), "--record", str(record), "--force"]
    )
    assert failed.exit_code != 0
    assert record.read_bytes() == OLD  # a missing map: no 199-byte MCAP in place of the file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.toml", "run.mcap"]


def test_drive_record_is_refused_replaced_and_kept_when_the_bus_is_down(tmp_path: Path) -> None:
    record = tmp_path / "drive.mcap"
    record.write_bytes(OLD)
    drive = ["drive", "--interface", "virtual", "--v", "0.4", "--duration", "0.3"]
    refused = CliRunner().invoke(
        joyunit, [*drive, "--channel", unique_channel(), "--record", str(record)]
    )
    assert refused.exit_code == 2 and "--record" in refused.output, refused.output
    assert record.read_bytes() == OLD

    down = ["drive", "--interface", "socketcan", "--channel", "robotstack-no-such-can0"]
    failed = CliRunner().invoke(joyunit, [*down, "--record", str(record), "--force"])
    assert failed.exit_code != 0
    assert record.read_bytes() == OLD
    assert os.listdir(tmp_path) == ["drive.mcap"]

    # No unit answers: the drive starts, latches "no feedback" and stops (exit 1). Its recording
    # is complete (the stop is in it) and replaces the file, as --force asked.
    faulted = CliRunner().invoke(
        joyunit, [*drive, "--channel", unique_channel(), "--record", str(record), "--force"]
    )
    assert faulted.exit_code == 1, faulted.output
    assert record.read_bytes()[:8] == b"\x89MCAP0\r\n"
    assert os.listdir(tmp_path) == ["drive.mcap"]


def test_map_align_refuses_an_existing_aligned_map_unless_forced(
    map_dir: Path, tmp_path: Path
) -> None:
    reference = map_dir / "map1.map"
    moving = tmp_path / "map2.map"
    moving.write_bytes((map_dir / "map2.map").read_bytes())
    target = tmp_path / "map2.aligned.map"
    target.write_bytes(OLD)
    args = ["align", "--reference", str(reference), str(moving)]
    # a straight route: se3 cannot fix the roll about it and refuses, the old file stays
    degenerate = CliRunner().invoke(map_group, [*args, "--force"])
    assert degenerate.exit_code == 1 and "degenerate geometry" in str(degenerate.exception)
    assert target.read_bytes() == OLD
    args = [*args, "--model", "planar"]

    refused = CliRunner().invoke(map_group, args)
    assert refused.exit_code == 2 and "exists; pass --force" in refused.output, refused.output
    assert target.read_bytes() == OLD

    broken = tmp_path / "broken.map"
    broken.write_bytes(b"not a map")
    failed = CliRunner().invoke(
        map_group, ["align", "--reference", str(broken), str(moving), "--force"]
    )
    assert failed.exit_code != 0
    assert target.read_bytes() == OLD
    assert sorted(os.listdir(tmp_path)) == ["broken.map", "map2.aligned.map", "map2.map"]

    forced = CliRunner().invoke(map_group, [*args, "--force"])
    assert forced.exit_code == 0, forced.output
    assert target.read_bytes() != OLD and target.stat().st_size > 1000
    assert sorted(os.listdir(tmp_path)) == ["broken.map", "map2.aligned.map", "map2.map"]
