"""Reads a LeRobot v3.0 dataset the way LeRobot lays it out, with pyarrow alone, and checks
it: `meta/info.json`, `meta/tasks.parquet`, `meta/episodes/*/*.parquet`, `meta/stats.json`
and the data files its `data_path` names. Episode boundaries must be contiguous and match
their lengths, `index` must run 0..N-1, `action` must be the next row's state within an
episode, and every frame must decode (PIL) to the shape info.json states. Prints a JSON
summary on stdout; exits non-zero, saying why, on the first fault.

Usage: check_dataset.py DATASET_DIR
"""

import io
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from PIL import Image

CAMERA = "observation.images.eye_in_hand"
DEFAULT = ["timestamp", "frame_index", "episode_index", "index", "task_index"]


def fail(why):
    print(why, file=sys.stderr)
    sys.exit(1)


def check(cond, why):
    if not cond:
        fail(why)


def read_info(root):
    info = json.loads((root / "meta/info.json").read_text())
    check(info["codebase_version"] == "v3.0", f"codebase_version {info['codebase_version']}")
    check(
        info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        f"data_path {info['data_path']}",
    )
    features = info["features"]
    for key in ["observation.state", "action", CAMERA, *DEFAULT]:
        check(key in features, f"info.json lacks feature {key}")
    check(features[CAMERA]["dtype"] == "image", f"{CAMERA}: {features[CAMERA]}")
    check(len(features[CAMERA]["shape"]) == 3, f"{CAMERA}: {features[CAMERA]}")
    check(features["observation.state"]["shape"] == [8], "state shape")
    check(len(features["observation.state"]["names"]) == 8, "state names")
    check(info["splits"] == {"train": f"0:{info['total_episodes']}"}, f"splits {info['splits']}")
    return info


def read_tasks(root, info):
    tasks = pq.read_table(root / "meta/tasks.parquet")
    check(tasks.column_names == ["task_index", "task"], f"tasks columns {tasks.column_names}")
    check(tasks.num_rows == info["total_tasks"], "total_tasks")
    check(tasks.schema.pandas_metadata["index_columns"] == ["task"], "tasks: task is not the index")
    return tasks.column("task").to_pylist()


def read_episodes(root, info):
    paths = sorted((root / "meta/episodes").glob("*/*.parquet"))
    check(paths, "no meta/episodes/*/*.parquet")
    episodes = pa.concat_tables([pq.read_table(p) for p in paths]).to_pylist()
    episodes.sort(key=lambda e: e["episode_index"])
    check(len(episodes) == info["total_episodes"], "total_episodes")
    at = 0
    for i, e in enumerate(episodes):
        check(e["episode_index"] == i, f"episode indices are not 0..: {e['episode_index']}")
        check(e["dataset_from_index"] == at, f"episode {i} starts at {e['dataset_from_index']}, not {at}")
        check(e["dataset_to_index"] - e["dataset_from_index"] == e["length"], f"episode {i} length")
        check(e["length"] > 0, f"episode {i} is empty")
        at = e["dataset_to_index"]
        for stat in ["min", "max", "mean", "std", "q01", "q50", "q99"]:
            check(len(e[f"stats/observation.state/{stat}"]) == 8, f"episode {i} state {stat}")
            check(np.array(e[f"stats/{CAMERA}/{stat}"]).shape == (3, 1, 1), f"episode {i} image {stat}")
        check(e["stats/observation.state/count"] == [e["length"]], f"episode {i} count")
    check(at == info["total_frames"], f"episodes hold {at} frames, info.json {info['total_frames']}")
    return episodes


def read_data(root, info, episodes):
    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in episodes})
    tables, row_groups = [], 0
    for chunk, file in files:
        path = root / info["data_path"].format(chunk_index=chunk, file_index=file)
        parquet = pq.ParquetFile(path)
        row_groups += parquet.num_row_groups
        meta = json.loads(parquet.schema_arrow.metadata[b"huggingface"])
        check(meta["info"]["features"][CAMERA]["_type"] == "Image", f"{path}: huggingface metadata")
        tables.append(parquet.read())
    data = pa.concat_tables(tables)
    check(data.num_rows == info["total_frames"], f"data holds {data.num_rows} rows")
    check(set(data.column_names) == set(info["features"]), f"columns {data.column_names}")
    image_type = data.schema.field(CAMERA).type
    check(
        pa.types.is_struct(image_type) and [f.name for f in image_type] == ["bytes", "path"],
        f"{CAMERA} is {image_type}",
    )
    return data, row_groups


def check_rows(data, info, episodes):
    n = data.num_rows
    index = data.column("index").to_numpy()
    check((index == np.arange(n)).all(), "index is not 0..N-1")
    state = np.array(data.column("observation.state").to_pylist(), dtype=np.float32)
    action = np.array(data.column("action").to_pylist(), dtype=np.float32)
    check(state.shape == (n, 8) and action.shape == (n, 8), f"state {state.shape}")
    episode = data.column("episode_index").to_numpy()
    frame = data.column("frame_index").to_numpy()
    timestamp = data.column("timestamp").to_numpy()
    check((data.column("task_index").to_numpy() == 0).all(), "task_index")
    for e in episodes:
        lo, hi = e["dataset_from_index"], e["dataset_to_index"]
        check((episode[lo:hi] == e["episode_index"]).all(), f"episode {e['episode_index']} rows")
        check((frame[lo:hi] == np.arange(hi - lo)).all(), f"episode {e['episode_index']} frame_index")
        check(np.allclose(timestamp[lo:hi], np.arange(hi - lo) / info["fps"], atol=1e-4), "timestamp")
        check((action[lo : hi - 1] == state[lo + 1 : hi]).all(), "action is not the next state")
        check((action[hi - 1] == state[hi - 1]).all(), "the last action is not its own state")
    quaternion = np.linalg.norm(state[:, 3:7], axis=1)
    check(np.allclose(quaternion, 1.0, atol=1e-3), "orientations are not unit quaternions")


def check_images(data, info):
    shape = tuple(info["features"][CAMERA]["shape"])
    formats = {}
    for batch in data.select([CAMERA]).to_batches():
        for image in batch.column(0).to_pylist():
            decoded = Image.open(io.BytesIO(image["bytes"]))
            formats[decoded.format] = formats.get(decoded.format, 0) + 1
            pixels = np.asarray(decoded.convert("RGB"))
            check(pixels.shape == shape, f"a frame is {pixels.shape}, info.json says {shape}")
    return formats


def check_stats(root, info):
    stats = json.loads((root / "meta/stats.json").read_text())
    for key in info["features"]:
        check(key in stats, f"stats.json lacks {key}")
    image = stats[CAMERA]
    for stat in ["min", "max", "mean", "std", "q01", "q10", "q50", "q90", "q99"]:
        value = np.array(image[stat])
        check(value.shape == (3, 1, 1), f"image {stat} shape {value.shape}")
        check(((0 <= value) & (value <= 1)).all(), f"image {stat} outside [0, 1]")
    check(stats["observation.state"]["count"] == [info["total_frames"]], "state count")
    return stats


def main():
    root = Path(sys.argv[1])
    info = read_info(root)
    tasks = read_tasks(root, info)
    episodes = read_episodes(root, info)
    data, row_groups = read_data(root, info, episodes)
    check_rows(data, info, episodes)
    formats = check_images(data, info)
    check_stats(root, info)
    summary = {
        "codebase_version": info["codebase_version"],
        "fps": info["fps"],
        "total_frames": info["total_frames"],
        "image_shape": info["features"][CAMERA]["shape"],
        "image_formats": formats,
        "tasks": tasks,
        "data_files": len({(e["data/chunk_index"], e["data/file_index"]) for e in episodes}),
        "row_groups": row_groups,
        "episodes": [
            {
                "episode_index": e["episode_index"],
                "length": e["length"],
                "recording": e["seeswitch/recording"],
                "part": e["seeswitch/part"],
                "kind": e["seeswitch/kind"],
                "modality": e["seeswitch/modality"],
                "actor": e["seeswitch/actor"],
            }
            for e in episodes
        ],
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
