"""Where a node's tick goes: the parts of one live tick, timed in-process (printed, never asserted).

    .venv/bin/python benchmarks/bench_tick.py [--controller aflc1] [--ticks 3000] [--rounds 5] [--paced]

Per side (batch of one, the scenario of `teleop up`) and per round, the mean
time per tick of each part the node loop (`runtime.loop.run_loop`) runs:

- ``controller``: `common.tick.control` (measurement and controller half);
- ``safety``: `runtime.loop.SafetyWatch.apply` (mode, safe state, limits);
- ``record``: building the state record;
- ``plant``: `common.tick.advance`;
- ``publish``: handing the outgoing message and the record to the node's sender thread (`runtime.sender`,
  which encodes, puts and records them);
- ``tick``: all of the above in the loop's order (what ``tick_work_us`` of a node summary counts);

and, off the loop's path but on its GIL: ``codec`` (the sender thread's encoding of the
message with its stamp to msgpack bytes), ``zenoh_put`` (`Publisher.put` on a
peer session with a subscriber in a second session, what the sender thread
does), ``validation`` (the inbox's decode,
checks and queueing of one delivered message, in Zenoh's callback thread)
and ``writer`` (the recorder thread writing one tick's two records).  Prints
the median over rounds, in µs.  ``--paced`` runs one tick per 1 ms period on
the nodes' `channel.loop.LoopTimer` (sleeping, then spinning, between ticks),
as a node does (`--spin`: the timer's spin before each deadline; near the
period, the CPU never idles); `--busy` waits instead by polling the clock
(no system call, no sleep: the CPU never idles); without either the ticks
run back to back.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import zenoh  # noqa: E402
from msgpack import Packer  # noqa: E402

from channel.loop import DEFAULT_SPIN_S, LoopTimer  # noqa: E402
from channel.zenoh_config import build_config, declare_publisher  # noqa: E402
from common import tick, topics  # noqa: E402
from common.codec import encode  # noqa: E402
from common.safety import SafetyParams  # noqa: E402
from common.validation import Limits  # noqa: E402
from runtime.config import build_setup  # noqa: E402
from runtime.inbox import Inbox  # noqa: E402
from runtime.loop import SafetyWatch  # noqa: E402
from runtime.mcap_schemas import schema_name_of  # noqa: E402
from runtime.mcap_writer import Recorder  # noqa: E402
from runtime.recorder import RecorderThread, SentCopy  # noqa: E402
from runtime.sender import SenderThread, stamped  # noqa: E402
from teleop.up import free_port  # noqa: E402

PARTS = ("controller", "safety", "record", "plant", "publish", "tick", "codec", "validation", "zenoh_put", "writer")


class _Payload:
    def __init__(self, data: bytes) -> None:
        self.data = data

    def to_bytes(self) -> bytes:
        return self.data


class _Sample:
    def __init__(self, data: bytes) -> None:
        self.payload = _Payload(data)


def one_round(
    role: str,
    controller: str,
    ticks: int,
    pub: zenoh.Publisher,
    null_pub: zenoh.Publisher,
    out: Path,
    paced: bool,
    spin_s: float,
    busy: bool = False,
) -> dict[str, float]:
    """Mean µs per tick of each part over `ticks` ticks of one side."""
    setup = build_setup(controller, "hard", 0.25, ticks * 1e-3)
    side = tick.master_side(setup) if role == "master" else tick.slave_side(setup)
    peer = tick.slave_side(setup) if role == "master" else tick.master_side(setup)
    recorder = RecorderThread(out / f"{role}.mcap")
    recorder.idle.clear()  # as in the loop: the recorder writes while the loop sleeps
    guard = SafetyWatch(role, SafetyParams(), recorder, time.time_ns())
    sent_topic = topics.M2S_SENT if role == "master" else topics.S2M_SENT
    state_topic = topics.MASTER_STATE if role == "master" else topics.SLAVE_STATE
    sender = SenderThread(null_pub, recorder.idle, SentCopy(recorder, sent_topic, state_topic))
    inbox = Inbox(tick.prior(side, 1), topics.S2M_DELIVERED if role == "master" else topics.M2S_DELIVERED, recorder,
                  Limits(max_age_s=10.0))  # fmt: skip
    pack = Packer().pack
    state, peer_state = tick.initial(side, 1), tick.initial(peer, 1)
    total = dict.fromkeys(PARTS, 0)
    clock = time.perf_counter_ns
    writer = Recorder(out / f"{role}-writer.mcap", compression="lz4")
    timer = LoopTimer(1e-3, start_ns=time.monotonic_ns() + 10_000_000, spin_s=spin_s) if paced and not busy else None
    due_ns = time.monotonic_ns() + 10_000_000
    pending: bytes | None = None
    with np.errstate(all="ignore"):
        for k in range(ticks + 1):
            # The peer's tick (what this side receives next) runs after this side's, as another process's would.
            peer_out = tick.control(peer, peer_state, k, k * 1e-3, tick.prior(peer, 1))
            peer_state = tick.advance(peer, peer_out.state, peer_out.actuation)
            delivered = pending
            pending = encode(dataclasses.replace(peer_out.outgoing, seq=k, t_send_s=time.time()))  # type: ignore[type-var]
            if delivered is None:
                continue
            if timer is not None:
                timer.wait_next()
            elif busy:
                while time.monotonic_ns() < due_ns:
                    pass
                due_ns += 1_000_000
            t0 = clock()
            inbox.on_sample(_Sample(delivered))  # type: ignore[arg-type]
            t1 = clock()
            rx = inbox.newest()
            t2 = clock()
            out_ = tick.control(side, state, k, k * 1e-3, rx)
            t3 = clock()
            stamp = time.time_ns()
            applied = guard.apply(k, stamp, inbox.last_fresh_ns, False, out_)
            t4 = clock()
            record: dict[str, Any] = {"t_s": k * 1e-3, **out_.signals, **out_.internals, "mode": guard.state.code,
                                      "safe": 0, "tau_applied": applied.torque_nm, "tick": k, "rx_seq": rx.seq,
                                      "missed": 0}  # fmt: skip
            t6 = clock()
            state = tick.advance(side, out_.state, applied)
            t7 = clock()
            sender.send(out_.outgoing, stamp, record)
            t8 = clock()
            payload = pack(stamped(out_.outgoing, stamp))
            t8c = clock()
            pub.put(payload)
            t9p = clock()
            writer.write(sent_topic, payload, stamp, stamp, schema_name_of(out_.outgoing))
            writer.write_state(state_topic, record, stamp)
            t9 = clock()
            for name, took in (("validation", t1 - t0), ("controller", t3 - t2), ("safety", t4 - t3),
                               ("record", t6 - t4), ("plant", t7 - t6), ("publish", t8 - t7),
                               ("tick", t8 - t2), ("codec", t8c - t8), ("zenoh_put", t9p - t8c),
                               ("writer", t9 - t9p)):  # fmt: skip
                total[name] += took
    recorder.idle.set()
    sender.close()
    recorder.close()
    writer.close()
    return {name: total[name] / ticks / 1e3 for name in PARTS}


def median_over(rounds: list[dict[str, float]]) -> dict[str, float]:
    return {name: statistics.median(r[name] for r in rounds) for name in PARTS}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="aflc1")
    p.add_argument("--ticks", type=int, default=3000)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--paced", action="store_true", help="one tick per 1 ms period on the nodes' timer, as live")
    p.add_argument("--spin", type=float, default=DEFAULT_SPIN_S, help="with --paced: the timer's spin (s)")
    p.add_argument("--busy", action="store_true", help="one tick per 1 ms, waiting by polling the clock")
    args = p.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(build_config(mode="peer", listen=[endpoint]))
    listener = zenoh.open(build_config(mode="client", connect=[endpoint]))
    key = topics.zenoh_key("bench_tick", "m2s/sent")
    got: list[int] = []
    sub = listener.declare_subscriber(key, lambda s: got.append(1))
    pub = declare_publisher(session, key)
    null_pub = declare_publisher(session, topics.zenoh_key("bench_tick", "unheard"))
    time.sleep(0.5)  # the subscription reaches the publisher's session
    with tempfile.TemporaryDirectory() as tmp:
        how = "back to back"
        if args.busy:
            how = "at 1 kHz, polling the clock between ticks"
        elif args.paced:
            how = f"paced at 1 kHz, spin {args.spin:g} s"
        print(f"{args.controller}, {args.ticks} ticks per round {how}, median over {args.rounds} rounds (µs per tick)")
        print(f"{'side':8s}" + "".join(f"{name:>12s}" for name in PARTS))
        for role in ("master", "slave"):
            rounds = [
                one_round(role, args.controller, args.ticks, pub, null_pub, Path(tmp), args.paced, args.spin, args.busy)
                for _ in range(args.rounds)
            ]
            med = median_over(rounds)
            print(f"{role:8s}" + "".join(f"{med[name]:12.1f}" for name in PARTS))
    print(f"(the subscriber got {len(got)} of the puts)")
    sub.undeclare()
    pub.undeclare()
    listener.close()
    session.close()


if __name__ == "__main__":
    main()
