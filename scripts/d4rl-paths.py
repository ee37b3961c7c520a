#!/usr/bin/env python3
"""Diffuser's Maze2D path segmentation, recomputed independently of the Rust code.

Reads a dataset written by `g2sd dataset generate` (safetensors, parsed here with the standard
library only) and follows the reference pipeline step by step:

1. `maze2d_set_terminals`: `timeouts[t] = at_goal[t] and not at_goal[t + 1]`, where `at_goal` is
   `||xy - (7, 9)|| < 0.5` (the fixed target of maze2d-large-v1); the last row is never a timeout.
2. `sequence_dataset`: a path is yielded at every row that is a terminal or a timeout; the rows
   after the last such row are never yielded.
3. `process_maze2d_episode`: every path loses its last row.
4. `SequenceDataset.make_indices` with `use_padding=False`: a path of `L` rows has
   `min(L - 1, 40000 - H, L - H)` window starts for horizon `H` (none when that is not positive).

Prints one JSON object: the path count, min / max / mean path length, and the number of windows
of each horizon given. Usage: `scripts/d4rl-paths.py DATASET [H ...]` (default H: 32 384).
"""

import array
import json
import math
import struct
import sys

TARGET = (7.0, 9.0)
THRESHOLD = 0.5
MAX_PATH_LENGTH = 40000


def read_tensor(path, name, typecode):
    with open(path, "rb") as f:
        (header_len,) = struct.unpack("<Q", f.read(8))
        header = json.loads(f.read(header_len))
        entry = header[name]
        begin, end = entry["data_offsets"]
        f.seek(8 + header_len + begin)
        values = array.array(typecode)
        values.frombytes(f.read(end - begin))
        meta = header.get("__metadata__", {})
    return values, entry["shape"], meta


def main():
    path = sys.argv[1]
    horizons = [int(h) for h in sys.argv[2:]] or [32, 384]
    obs, shape, meta = read_tensor(path, "observations", "f")
    n, width = shape
    try:
        terminals, _, _ = read_tensor(path, "terminals", "B")
    except KeyError:
        terminals = bytes(n)
    at_goal = [
        math.hypot(obs[i * width] - TARGET[0], obs[i * width + 1] - TARGET[1]) < THRESHOLD
        for i in range(n)
    ]
    timeouts = [at_goal[i] and not at_goal[i + 1] for i in range(n - 1)] + [False]
    lengths = []
    episode = 0
    for i in range(n):
        episode += 1
        if terminals[i] or timeouts[i]:
            lengths.append(episode - 1)  # process_maze2d_episode drops the last row
            episode = 0
    windows = {
        str(h): sum(max(0, min(L - 1, MAX_PATH_LENGTH - h, L - h)) for L in lengths)
        for h in horizons
    }
    print(
        json.dumps(
            {
                "dataset_hash": json.loads(meta.get("g2sd", "{}")).get("content_hash"),
                "rows": n,
                "paths": len(lengths),
                "min_length": min(lengths),
                "max_length": max(lengths),
                "mean_length": sum(lengths) / len(lengths),
                "windows": windows,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
