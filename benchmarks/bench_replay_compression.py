"""Replay segment compression: file size and write cost of each codec, on segments a run wrote.

Each segment is read back (its content hash checked) and written again, once
per codec and repeat, through the same ``save_checkpoint`` a training run
uses (temp file, fsync, rename); the fastest repeat is kept, then the file is
read back and timed (with the hash check a resume does). Give it real segments, e.g. from a default run that
keeps its replay (``training.keep_replay: true``) or one still running:

    python benchmarks/bench_replay_compression.py registry/runs/RUN_ID/replay/seg_*.h5
    python benchmarks/bench_replay_compression.py seg_0.h5 --codecs none lzf gzip-1 gzip-4 --repeats 3 --json

Sizes are file sizes; ``ratio`` is the file size over the uncompressed
tensor bytes. On a shared machine keep ``--repeats`` at 3 or more.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from ldectl.store.checkpoint import load_checkpoint, save_checkpoint
from ldectl.store.compression import COMPRESSIONS

DEFAULT_CODECS = ("none", "lzf", "gzip-1", "gzip-4", "gzip-9")


def bench_segment(path: Path, codecs: list[str], repeats: int, scratch: Path) -> dict:
    """Size and best-of-``repeats`` write and read time of ``path`` stored with each codec."""
    segment = load_checkpoint(path)
    tensors = {key: value.numpy() for key, value in segment.tensors.items()}
    raw = sum(array.nbytes for array in tensors.values())
    attrs = {k: v for k, v in segment.attrs.items() if k not in ("format", "format_version", "ldectl_version", "content_sha256")}
    rows = []
    for codec in codecs:
        out = scratch / f"{path.stem}-{codec}.h5"
        write_s = read_s = float("inf")
        for _ in range(repeats):
            out.unlink(missing_ok=True)
            start = time.perf_counter()
            save_checkpoint(out, tensors=tensors, attrs=attrs, spec_text="", compression=codec)
            write_s = min(write_s, time.perf_counter() - start)
            start = time.perf_counter()
            load_checkpoint(out)
            read_s = min(read_s, time.perf_counter() - start)
        size = out.stat().st_size
        out.unlink()
        rows.append({"codec": codec, "bytes": size, "ratio": round(size / raw, 4), "write_s": round(write_s, 3),
                     "read_s": round(read_s, 3)})
    return {"segment": path.name, "transitions": int(segment.attrs.get("count", 0)), "tensor_bytes": raw, "codecs": rows}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("segments", nargs="+", type=Path, help="replay segment files (seg_<n>.h5)")
    parser.add_argument("--codecs", nargs="+", default=list(DEFAULT_CODECS), choices=COMPRESSIONS,
                        help=f"codecs to compare (default: {' '.join(DEFAULT_CODECS)})")
    parser.add_argument("--repeats", type=int, default=3, help="writes per codec; the fastest counts (default: 3)")
    parser.add_argument("--scratch", type=Path, default=None,
                        help="folder for the test writes (default: the system temp folder; pick one on the registry's disk)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="ldectl-bench-replay-", dir=args.scratch) as tmp:
        results = [bench_segment(path, args.codecs, max(1, args.repeats), Path(tmp)) for path in args.segments]
    totals = {codec: {"bytes": sum(r["codecs"][i]["bytes"] for r in results),
                      "write_s": round(sum(r["codecs"][i]["write_s"] for r in results), 3)}
              for i, codec in enumerate(args.codecs)}
    if args.json:
        print(json.dumps({"schema_version": 1, "segments": results, "totals": totals}))
        return 0
    print(f"{'segment':<16} {'transitions':>11} {'codec':<7} {'MB':>8} {'ratio':>6} {'write s':>8} {'read s':>7}")
    for result in results:
        for row in result["codecs"]:
            print(f"{result['segment']:<16} {result['transitions']:>11} {row['codec']:<7} {row['bytes'] / 1e6:>8.1f} "
                  f"{row['ratio']:>6.3f} {row['write_s']:>8.2f} {row['read_s']:>7.2f}")
    for codec, total in totals.items():
        print(f"{'all':<16} {'':>11} {codec:<7} {total['bytes'] / 1e6:>8.1f} {'':>6} {total['write_s']:>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
