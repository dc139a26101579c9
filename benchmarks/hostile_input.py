"""What hostile datagrams cost the ground station's receive path (issue 11 item 8).

The stream tests/test_fuzz.py sends at a GCS during a mission (a quarter random bytes, a
quarter mutated valid frames, half valid frames with hostile values, all from a stranger,
system 77) goes over real UDP on 127.0.0.1 from a sender process to a real GCS transport
(gcs/link/transport.py, udpin) on this process's event loop, its messages delivered to a
Fleet as in a mission; the sender keeps the GCS's receive queue busy but never full
(the kernel drops none, checked). Twice per round, alternating:

- ``ours``: the transport as it is (gcs/link/frame_decoder.py);
- ``pymavlink``: the same transport with pymavlink's ``parse_buffer`` as the decoder (the
  reference every count is checked against).

Per run: ``cpu_us_per_datagram`` (this process's CPU time from the first datagram to the
last, per datagram), ``datagrams_per_wall_s`` and ``malformed`` (pieces of bad data
counted; equal in both by construction, checked). ``ratio`` = pymavlink's CPU per datagram
over ours, median of the same-round ratios. Prints one JSON object.

    python benchmarks/hostile_input.py [--datagrams 30000] [--rounds 2]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from mavclient import free_udp_port  # noqa: E402

from gcs.link import transport as transport_module  # noqa: E402
from gcs.link.clock import MissionClock  # noqa: E402
from gcs.link.fleet import Fleet  # noqa: E402

# benchmarks/run_all.py: RESULTS.md's figures, (label, path into the JSON)
HEADLINE = [
    ("ours: CPU per datagram, us (round 1)", "rounds.0.ours.cpu_us_per_datagram"),
    ("ours: CPU per datagram, us (round 2)", "rounds.1.ours.cpu_us_per_datagram"),
    (
        "pymavlink's parser: CPU per datagram, us (round 1)",
        "rounds.0.pymavlink.cpu_us_per_datagram",
    ),
    (
        "pymavlink's parser: CPU per datagram, us (round 2)",
        "rounds.1.pymavlink.cpu_us_per_datagram",
    ),
    ("pymavlink's CPU over ours (median of rounds)", "ratio"),
    ("ours: datagrams per wall s (round 1)", "rounds.0.ours.datagrams_per_wall_s"),
    ("pieces of bad data counted (both alike)", "rounds.0.ours.malformed"),
]
SENDER = """
import sys
sys.path.insert(0, sys.argv[3])
from test_fuzz import hostile_datagrams, send_paced
datagrams = hostile_datagrams(int(sys.argv[2]), seed=9, sysid=77)
print("ready", flush=True)
sys.stdin.readline()
print(send_paced(datagrams, int(sys.argv[1]), 256, 1 << 20), flush=True)
"""


class PymavlinkDecoder:
    """pymavlink's own parser behind the FrameDecoder interface."""

    def __init__(self, codec) -> None:
        self.codec = codec

    def parse(self, data: bytes) -> list:
        return self.codec.parse_buffer(data) or []

    def reset(self) -> None:
        self.codec.buf, self.codec.buf_index = bytearray(), 0


async def _run(decoder: type, count: int) -> dict[str, float]:
    port = free_udp_port()
    fleet = Fleet(MissionClock(5.0), (0.0, 0.0, 0.0))
    saved = transport_module.FrameDecoder
    transport_module.FrameDecoder = decoder
    try:
        transport = await transport_module.open_transport(f"udpin:127.0.0.1:{port}", fleet._route)
        received = 0
        feed = transport.feed

        def counted(data: bytes, addr) -> None:
            nonlocal received
            received += 1
            feed(data, addr)

        transport.feed = counted
        sender = subprocess.Popen(
            [sys.executable, "-c", SENDER, str(port), str(count), str(ROOT / "tests")],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        try:
            await asyncio.to_thread(sender.stdout.readline)
            cpu0, wall0 = time.process_time(), time.monotonic()
            sender.stdin.write("go\n")
            sender.stdin.flush()
            while received < count and sender.poll() is None:
                await asyncio.sleep(0.01)
            cpu, wall = time.process_time() - cpu0, time.monotonic() - wall0
            drops = int(sender.stdout.readline() or -1)
        finally:
            sender.kill()
            sender.wait()
            transport.close()
    finally:
        transport_module.FrameDecoder = saved
    assert drops == 0 and received == count, (drops, received, count)
    return {
        "cpu_us_per_datagram": round(cpu / count * 1e6, 2),
        "datagrams_per_wall_s": round(count / wall),
        "malformed": transport.stats.malformed,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python benchmarks/hostile_input.py")
    parser.add_argument("--datagrams", type=int, default=30_000)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args(argv)
    decoders = {"ours": transport_module.FrameDecoder, "pymavlink": PymavlinkDecoder}
    rounds = []
    for i in tqdm(range(args.rounds), desc="rounds", unit="round"):
        order = list(decoders) if i % 2 == 0 else list(decoders)[::-1]
        runs = {name: asyncio.run(_run(decoders[name], args.datagrams)) for name in order}
        assert runs["ours"]["malformed"] == runs["pymavlink"]["malformed"], runs
        cpu = {name: run["cpu_us_per_datagram"] for name, run in runs.items()}
        rounds.append({**runs, "ratio": round(cpu["pymavlink"] / cpu["ours"], 2)})
    print(json.dumps({
        "task": f"{args.datagrams} hostile datagrams (tests/test_fuzz.py, seed 9, from system "
                "77) over UDP on 127.0.0.1 into a GCS transport and Fleet",
        "rounds": rounds,
        "ratio": statistics.median(r["ratio"] for r in rounds),
    }, indent=1))  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
