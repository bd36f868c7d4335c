"""A recorded feed played back at its own timestamps (``serve --replay-feed``): the advice it would have given."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from google.protobuf import json_format
from google.transit import gtfs_realtime_pb2 as rt

from safestop.cli.main import main
from safestop.serve.replay import REPLAY_EPOCH_S

RECORDED = Path(__file__).parent / "data" / "serve" / "bellaire-4bus-noisy.ndjson"
ARGS = ["serve", "--scenario", "bellaire-4bus", "--horizon", "5", "--epoch", str(REPLAY_EPOCH_S)]


def _play(source: Path, data: Path, capsys: pytest.CaptureFixture[str]) -> tuple[dict[str, object], list[dict]]:
    main([*ARGS, "--replay-feed", str(source), "--clock", "feed", "--data", str(data)])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    lines = (data / "advice.ndjson").read_text().splitlines()
    return summary, [json.loads(x) for x in lines]


def test_a_recorded_feed_gives_advice_every_second_at_its_own_time(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    summary, advice = _play(RECORDED, tmp_path / "out", capsys)
    messages = [json.loads(x) for x in RECORDED.read_text().splitlines()]
    assert summary["messages"] == len(messages) and summary["messages_refused"] == {}
    assert summary["advice_given"] == len(advice) and summary["reports_rejected"] == {}
    first = int(messages[0]["header"]["timestamp"]) - REPLAY_EPOCH_S
    last = int(messages[-1]["header"]["timestamp"]) - REPLAY_EPOCH_S
    for vehicle in {a["vehicle_id"] for a in advice}:
        seconds = [a["t_s"] for a in advice if a["vehicle_id"] == vehicle]
        assert seconds == sorted(seconds)  # in the order given: the feed's own time
        # from its first report on, the bus has advice for every second up to the recording's end
        assert set(range(seconds[0], last + 1)) <= set(seconds), vehicle
        assert first <= seconds[0]
        assert all(a["computed_at"] == REPLAY_EPOCH_S + a["t_s"] for a in advice if a["vehicle_id"] == vehicle)
    snapshot = json.loads((tmp_path / "out" / "advice-last.json").read_text())
    assert snapshot["t_s"] == last and snapshot["accepted"] == summary["reports_accepted"]


def test_a_folder_of_messages_plays_the_same_and_a_bad_message_is_counted(tmp_path: Path,
                                                                          capsys: pytest.CaptureFixture[str]) -> None:
    _, from_file = _play(RECORDED, tmp_path / "a", capsys)
    folder = tmp_path / "messages"
    folder.mkdir()
    for i, line in enumerate(RECORDED.read_text().splitlines()):
        if i % 2:  # half as protobuf, half as JSON
            msg = json_format.Parse(line, rt.FeedMessage())
            (folder / f"{i:05d}.pb").write_bytes(msg.SerializeToString())
        else:
            (folder / f"{i:05d}.json").write_text(line)
    (folder / "00002.5.pb").write_bytes(b"\x0a\xff\xff\xff")  # a damaged message in the middle
    summary, from_folder = _play(folder, tmp_path / "b", capsys)
    assert summary["messages_refused"] == {"malformed": 1}
    assert from_folder == from_file


@pytest.mark.parametrize(("extra", "flag"), [([], "--data"), (["--clock", "wall"], "--clock"),
                                             (["--clock", "sometimes"], "--clock")])
def test_replay_feed_refuses_bad_flags_in_one_line(extra: list[str], flag: str, tmp_path: Path,
                                                  capsys: pytest.CaptureFixture[str]) -> None:
    data = ["--data", str(tmp_path / "out")] if flag != "--data" else []
    with pytest.raises(SystemExit) as exc:
        main([*ARGS, "--replay-feed", str(RECORDED), *data, *extra])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and flag in err[0], err
    assert not (tmp_path / "out").exists()


def test_replay_feed_of_nothing_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "empty").mkdir()
    for source in (tmp_path / "nosuch.ndjson", tmp_path / "empty"):
        with pytest.raises(SystemExit) as exc:
            main([*ARGS, "--replay-feed", str(source), "--data", str(tmp_path / "out")])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--replay-feed" in err[0], err
    assert not (tmp_path / "out").exists()
