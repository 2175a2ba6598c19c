"""The peers' result lines as `zenform bench` reads them, and why a peer that is not set up is skipped."""

from __future__ import annotations

from zenform.bench import peers


def test_result_lines_are_read_as_the_peers_print_them():
    dora_log = ("run.sh: dora 1.1.0, N=9 rounds=500, load 2.01 5.66 6.73, dir /x\n"
                "dora N=9 all alive after 1.06s (from world start)\n"
                "dora N=9 rounds/s 704  round p50 1.40 ms p99 2.45 ms\n"
                "dora N=9 check rounds 500/500 answers 4509 (expected 4509) stale 0 dups 0 bad_rounds 0\n")
    assert peers.parse_rounds(dora_log, "dora") == {"rounds_per_s": 704.0, "round_p50_ms": 1.40, "round_p99_ms": 2.45}
    assert peers.parse_rounds("bare N=9 rounds/s 1552  round p50 0.61 ms p99 0.90 ms\n", "") == {
        "rounds_per_s": 1552.0, "round_p50_ms": 0.61, "round_p99_ms": 0.90}
    assert peers.parse_rounds("dora N=9 check rounds 3/500 answers 27\n", "dora") is None


def test_a_peer_that_is_not_set_up_is_skipped_with_the_command_that_sets_it_up(tmp_path, monkeypatch):
    monkeypatch.setenv(peers.DORA_VENV_ENV, str(tmp_path / "no-venv"))
    why = peers.dora_missing()
    if (peers.DORA_PEER / "run.sh").is_file():
        assert why == (f"the dora-rs peer was skipped: no {tmp_path / 'no-venv' / 'bin' / 'dora'} "
                       f"(bash {peers.DORA_PEER / 'setup.sh'} makes it; DORA_BENCH_VENV names another venv)")
    else:
        assert why == f"the dora-rs peer was skipped: no {peers.DORA_PEER / 'run.sh'}"
    (tmp_path / "no-venv" / "bin").mkdir(parents=True)
    (tmp_path / "no-venv" / "bin" / "dora").write_text("")
    assert peers.dora_missing() == (None if (peers.DORA_PEER / "run.sh").is_file() else why)


def test_a_skipped_peer_is_said_even_when_it_was_the_only_section():
    from zenform.bench.measure import format_table

    machine = {"cores": 2, "platform": "p", "python": "3", "zenoh": "1", "load_avg_start": [0.0], "load_avg_end": [0.0]}
    why = "the dora-rs peer was skipped: no /x/bin/dora"
    text = format_table({"machine": machine, "settings": {"topology": "t"}, "bench_seconds": 0.0, "dora_note": why})
    assert text.splitlines()[-1] == why
