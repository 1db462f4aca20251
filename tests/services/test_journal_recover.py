"""One flipped bit in a journal record's length field is corruption, not a torn tail: the policy server
refuses to start, keeps the file as it is and copies it aside; ``--journal-recover`` applies the intact
records and still keeps every byte of the damaged file in the copy (real processes)."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from services.policy.journal import Journal, JournalCorrupt, read_journal

from .procs import Mesh, wait_alive

X0 = np.array([0.45, -0.1, 0.25])


def ask_status(node, tries=50):
    """The policy's status; its token is declared before its queryables, so the first asks may find none."""
    for _ in range(tries):
        try:
            return node.request(node.keys.policy_ctl("status"), timeout=10)
        except ConnectionError:
            time.sleep(0.1)
    raise AssertionError("the policy never answered status")


def journal_with_offsets(path, model, n=50):
    """A journal of ``n`` corrections; returns the byte offset of every record's frame."""
    j = Journal.create(path, model)
    offsets = []
    rng = np.random.default_rng(0)
    for _ in range(n):
        offsets.append(path.stat().st_size)
        j.record_correction(X0 + rng.uniform(-0.05, 0.05, 3), rng.uniform(-0.01, 0.01, 3))
    j.close()
    return offsets


@pytest.mark.parametrize("byte, bit", [(3, 0x01), (2, 0x01), (1, 0x80), (3, 0x80)])
def test_a_flipped_length_bit_is_corruption_with_the_intact_records_kept(model_file, tmp_path, byte, bit):
    path = tmp_path / "j"
    offsets = journal_with_offsets(path, model_file)
    data = bytearray(path.read_bytes())
    data[offsets[20] + byte] ^= bit  # the big-endian uint32 length of record 20
    path.write_bytes(bytes(data))
    with pytest.raises(JournalCorrupt) as info:
        read_journal(path)
    assert len(info.value.contents.records) == 20
    assert path.read_bytes() == bytes(data)  # the reader never cuts


def test_the_policy_server_refuses_a_corrupt_journal_and_keeps_it(model_file, tmp_path):
    path = tmp_path / "j"
    offsets = journal_with_offsets(path, model_file)
    data = bytearray(path.read_bytes())
    data[offsets[20] + 2] ^= 0x01  # length + 256: the rest of the file would read as one long torn frame
    damaged = bytes(data)
    path.write_bytes(damaged)
    argv = [sys.executable, "-m", "services.policy.server", "--load", str(model_file), "--journal", str(path),
            "--listen", "tcp/127.0.0.1:0"]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert "corrupt" in proc.stderr and "--journal-recover" in proc.stderr
    assert path.read_bytes() == damaged
    copies = list(tmp_path.glob("j.corrupt-*"))
    assert len(copies) == 1 and copies[0].read_bytes() == damaged

    mesh = Mesh(1)
    try:
        mesh.start(0, "services.policy.server", "--load", str(model_file), "--journal", str(path),
                   "--journal-recover", "--clock", "realtime", log=tmp_path / "recover.log")
        with mesh.node() as node:
            wait_alive(node, ["policy"], timeout=120)
            status = ask_status(node)
            assert status["n_corrections"] == 20  # the intact records, applied
    finally:
        mesh.stop()
    assert copies[0].read_bytes() == damaged  # every byte of the damaged journal survives in the copy
    assert len(read_journal(path).records) == 20  # the fresh journal holds what was applied
