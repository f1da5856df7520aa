"""The recording relay: `channel.relay_cli` plus ``--out DIR`` to record ``DIR/relay.mcap``.

Recorded through the relay's event hook: each message as received (topic
``<dir>/sent``, log time = arrival) and as released (``<dir>/delivered``,
log time = release), publish time the sender's stamp; the relay's final
counters as metadata "summary"; the delay profile, loss model and seed as
metadata "channel_model" (JSON, also in the summary).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from channel import relay_cli
from channel.loop import DEFAULT_SPIN_S
from channel.realtime import cpu_usage, prepare_process, run_as_main
from channel.relay import EventHook, RefusedHook
from channel.relay_refusals import diagnostics_metadata, diagnostics_record
from common import SCHEMA_VERSION, topics
from common.reasons import Reason
from runtime import VERSION
from runtime.recorder import RecorderThread

STREAMS = {
    ("received", "m2s"): topics.M2S_SENT,
    ("released", "m2s"): topics.M2S_DELIVERED,
    ("received", "s2m"): topics.S2M_SENT,
    ("released", "s2m"): topics.S2M_DELIVERED,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Run the relay until SIGINT or SIGTERM, recording when asked; print its summary as one JSON line."""
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--out", default=None)
    pre.add_argument("--spin", type=float, default=None)
    pre.add_argument("--nice", type=int, default=0)
    known, rest = pre.parse_known_args(argv)
    if (known.out is None and known.spin is None and not known.nice) or "-h" in rest or "--help" in rest:
        return relay_cli.main(rest)
    args = relay_cli.build_parser().parse_args(rest)
    try:
        profile, loss = relay_cli.checked_args(args)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s")
    if known.out is not None:
        Path(known.out).mkdir(parents=True, exist_ok=True)
    stop, realtime = prepare_process("relay", known.nice, args.rt_priority)
    meta = {
        "relay": {"session": args.session, "delay_s": repr(float(args.delay)), "version": VERSION},
        "node": {"role": "relay", "version": VERSION, "schema_version": str(SCHEMA_VERSION), "session": args.session},
        "channel_model": {
            "json": json.dumps({"profile": profile.to_dict(), "loss": loss.to_dict(), "seed": args.seed}),
        },
    }
    recorder = RecorderThread(Path(known.out) / "relay.mcap", meta) if known.out is not None else None
    on_event: EventHook | None = None
    on_refused: RefusedHook | None = None
    if recorder is not None:
        relayed, record = recorder.relayed, recorder.state
        recorder.metadata("diagnostics", diagnostics_metadata())

        def on_event(kind: str, direction: str, payload: bytes, t_ns: int) -> None:
            topic = STREAMS.get((kind, direction))
            if topic is not None:
                relayed(topic, payload, t_ns)

        def on_refused(direction: str, reason: Reason, seq: int, count: int, t_ns: int) -> None:
            record(topics.RELAY_DIAGNOSTICS, diagnostics_record(direction, reason, seq, count), t_ns)

    summary: dict[str, Any] = {}
    try:
        spin_s = DEFAULT_SPIN_S if known.spin is None else known.spin
        summary = relay_cli.serve(args, profile, loss, stop, spin_s=spin_s, on_event=on_event, on_refused=on_refused)
        summary.update(dataclasses.asdict(cpu_usage()))
        summary["realtime"] = realtime or f"SCHED_FIFO {args.rt_priority}"
    finally:
        if recorder is not None:
            recorder.metadata("summary", {"json": json.dumps(summary)})
            recorder.close()
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    run_as_main(main)
