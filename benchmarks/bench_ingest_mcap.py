"""Benchmark MCAP ingest: this project's reader vs rosbags, mcap_ros2 and a raw record walk.

Writes a 60 s log at the spec rates (250 Hz pose, 500 Hz imu/esc/odometry/controller, plus
simulator ground truth) with ``write_run_mcap``, then measures messages per second of each way
of reading it, in one process, and peak memory (tracemalloc) of ``read_ros_columns``. Rows compare
like with like: "file -> arrays" starts from the file (ours reads every topic into tables, the
rosbags row only the fixed-layout topics), "decode only" starts from the fixed-layout topics'
payloads already in memory as bytes.
Run: ``python benchmarks/bench_ingest_mcap.py [--seconds 60]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
from collections.abc import Callable
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from fahex_analysis.flightlog import Provenance, RunId
from fahex_analysis.ingest.ros_reader import read_ros_columns
from fahex_analysis.ingest.topics import TopicMap
from fahex_analysis.logformat.cdr import FixedLayout, layout_from_payload
from fahex_analysis.logformat.mcap_writer import write_run_mcap
from fahex_analysis.logformat.messages import parse_schema
from fahex_analysis.logformat.samples import random_run_tables

FIXED = (
    "/vrpn_mocap/fahex/pose",
    "/fahex/imu",
    "/fahex/esc",
    "/fahex/odometry",
    "/fahex/controller",
)


def _best(fn: Callable[[], int], repeat: int) -> tuple[float, int]:
    best = float("inf")
    n = 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        n = fn()
        best = min(best, time.perf_counter() - t0)
    return best, n


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)

    tables = random_run_tables(np.random.default_rng(0), args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "exp1_geo_nominal_run01.mcap"
        t_write, _ = _best(
            lambda: (
                write_run_mcap(
                    path,
                    tables,
                    run=RunId("exp1", "geo", "nominal", 1),
                    metadata={},
                    start_ns=1_700_000_000_000_000_000,
                )
                or 0
            ),
            args.repeat,
        )
        size = path.stat().st_size

        def ours(fixed_only: bool = False) -> int:
            prov = Provenance()
            read_ros_columns(path, TopicMap(), prov)
            return sum(n for t, n in prov.message_counts.items() if t in FIXED or not fixed_only)

        def raw() -> int:
            with open(path, "rb") as fh:
                return sum(1 for _ in make_reader(fh).iter_messages(log_time_order=False))

        # Payloads of the fixed-layout topics, read once: the per-message decoders are timed on
        # decoding alone (their container iteration would cost the "raw" row on top).
        with open(path, "rb") as fh:
            preloaded = [
                (schema.name, schema.data.decode(), message.data)
                for schema, _channel, message in make_reader(fh).iter_messages(
                    topics=list(FIXED), log_time_order=False
                )
            ]

        def fixed_only_iter(decode: Callable[[str, str, bytes], object]) -> int:
            for name, text, data in preloaded:
                decode(name, text, data)
            return len(preloaded)

        stores: dict[str, object] = {}

        def rosbags_decode(name: str, text: str, data: bytes) -> object:
            if name not in stores:
                from rosbags.typesys import Stores, get_typestore

                store = get_typestore(Stores.EMPTY)
                store.register(parse_schema(name, text))
                stores[name] = store
            return stores[name].deserialize_cdr(data, name)  # type: ignore[attr-defined]

        factory = DecoderFactory()
        decoders: dict[str, Callable[[bytes], object]] = {}

        def mcap_ros2_decode(name: str, text: str, data: bytes) -> object:
            if name not in decoders:
                with open(path, "rb") as fh:
                    summary = make_reader(fh).get_summary()
                assert summary is not None
                schema = next(s for s in summary.schemas.values() if s.name == name)
                decoder = factory.decoder_for("cdr", schema)
                assert decoder is not None
                decoders[name] = decoder
            return decoders[name](data)

        layouts: dict[str, FixedLayout] = {}

        def ours_decode_only() -> int:
            # The same input as the per-message decoders: the payloads as bytes, per topic.
            by_type: dict[str, list[bytes]] = {}
            for name, _text, data in preloaded:
                by_type.setdefault(name, []).append(data)
            for name, payloads in by_type.items():
                if name not in layouts:
                    text = next(t for n, t, _ in preloaded if n == name)
                    layouts[name] = layout_from_payload(parse_schema(name, text), name, payloads[0])
                layouts[name].decode(payloads)
            return len(preloaded)

        def rosbags_file_to_messages() -> int:
            n = 0
            with open(path, "rb") as fh:
                for schema, _channel, message in make_reader(fh).iter_messages(
                    topics=list(FIXED), log_time_order=False
                ):
                    rosbags_decode(schema.name, schema.data.decode(), message.data)
                    n += 1
            return n

        rows = [
            (
                "file -> arrays",
                "read_ros_columns (all topics -> tables)",
                *_best(ours, args.repeat),
            ),
            (
                "file -> arrays",
                "mcap reader + rosbags (fixed topics)",
                *_best(rosbags_file_to_messages, 1),
            ),
            ("file -> arrays", "raw record iteration (mcap reader)", *_best(raw, args.repeat)),
            (
                "decode only",
                "FixedLayout.decode (fixed topics)",
                *_best(ours_decode_only, args.repeat),
            ),
            (
                "decode only",
                "rosbags deserialize_cdr (fixed topics)",
                *_best(lambda: fixed_only_iter(rosbags_decode), 1),
            ),
            (
                "decode only",
                "mcap_ros2 decoder (fixed topics)",
                *_best(lambda: fixed_only_iter(mcap_ros2_decode), 1),
            ),
        ]
        tracemalloc.start()
        ours()
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()

    rosbags_rate = {
        "file -> arrays": rows[1][3] / rows[1][2],
        "decode only": rows[4][3] / rows[4][2],
    }
    print(
        f"log: {args.seconds:.0f} s, {rows[0][3]} messages, file {size / 1e6:.1f} MB, "
        f"written in {t_write:.3f} s ({rows[0][3] / t_write / 1e3:.0f} k msg/s)"
    )
    print(f"{'method':<54} {'messages':>9} {'time s':>8} {'k msg/s':>9} {'x rosbags':>10}")
    for kind, name, seconds, n in rows:
        rate = n / seconds
        label = f"[{kind}] {name}"
        print(
            f"{label:<54} {n:>9} {seconds:>8.3f} {rate / 1e3:>9.0f} "
            f"{rate / rosbags_rate[kind]:>10.1f}"
        )
    print(
        f"read_ros_columns peak traced memory: {peak / 1e6:.1f} MB ({peak / size:.1f} x file size)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
