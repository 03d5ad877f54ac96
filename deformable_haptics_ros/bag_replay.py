"""Read a recorded bag's stylus poses for the mock device (``mock.replay_bag``).

A rosbag2 bag (a directory with ``metadata.yaml`` and its MCAP file, or one
``.mcap`` file) holds the ``haptic/pose`` messages a bridge published. Their
positions, in the device frame, against their header stamps relative to the
first one, are the :class:`haptic_bridge.mock.ReplayTrajectory` the mock device
follows (linear interpolation; the library never reads a bag). Messages are
decoded from the bag's own ``ros2msg`` schema with ``mcap-ros2-support``, so a
bag written by ``ros2 bag record -s mcap`` reads the same as one of ``record``.

Every problem is one ValueError naming the path and what to do: no such path,
a directory that is no bag, an unreadable metadata.yaml or MCAP file, no pose
topic, fewer than two poses, poses in more than one frame.
"""
from __future__ import annotations

import os
import pathlib
from typing import List, Optional, Tuple

import numpy as np
import yaml

from haptic_bridge.mock import ReplayTrajectory
from deformable_haptics_ros.rosbag2_format import METADATA_FILE

__all__ = ['POSE_TYPE', 'bag_mcap_files', 'load_pose_trajectory', 'read_poses']

POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
POSE_TOPIC_SUFFIX = 'haptic/pose'


def _fail(path, what: str) -> ValueError:
    return ValueError(' '.join(f'bag {os.fspath(path)!r}: {what}'.split()))


def bag_mcap_files(path: os.PathLike) -> List[pathlib.Path]:
    """The MCAP files of a bag directory (from its metadata.yaml) or the one file given.

    Raises:
        ValueError: no such path, no bag there, or an unreadable metadata.yaml.
    """
    bag = pathlib.Path(path)
    if not os.fspath(path):
        raise ValueError('bag path is empty: give a bag directory or an .mcap file')
    if not bag.exists():
        raise _fail(path, 'does not exist (give the directory `record` wrote, or its '
                    '.mcap file)')
    if bag.is_file():
        return [bag]
    meta = bag / METADATA_FILE
    if not meta.is_file():
        found = sorted(bag.glob('*.mcap'))
        if found:
            return found
        raise _fail(path, f'is a directory without {METADATA_FILE} or .mcap files: not a '
                    'rosbag2 bag')
    try:
        info = yaml.safe_load(meta.read_text(encoding='utf-8'))['rosbag2_bagfile_information']
        storage = info.get('storage_identifier')
        files = [bag / name for name in info['relative_file_paths']]
    except (yaml.YAMLError, KeyError, TypeError, AttributeError, UnicodeDecodeError) as exc:
        raise _fail(path, f'{METADATA_FILE} is not rosbag2 metadata '
                    f'({type(exc).__name__}: {exc}); re-record the run') from None
    if storage != 'mcap':
        raise _fail(path, f'storage is {storage!r}; only MCAP bags can be replayed '
                    '(record with `record` or `ros2 bag record -s mcap`)')
    missing = [f.name for f in files if not f.is_file()]
    if missing or not files:
        raise _fail(path, f'{METADATA_FILE} names {missing or "no files"} but they are not '
                    'in the directory')
    return files


def _pose_channel(summary, path) -> Tuple[str, int]:
    candidates = [(c.topic, cid) for cid, c in summary.channels.items()
                  if summary.schemas.get(c.schema_id) is not None
                  and summary.schemas[c.schema_id].name == POSE_TYPE
                  and c.topic.rstrip('/').endswith(POSE_TOPIC_SUFFIX)]
    if len(candidates) != 1:
        topics = sorted(c.topic for c in summary.channels.values())
        raise _fail(path, f'needs exactly one {POSE_TYPE} topic named .../{POSE_TOPIC_SUFFIX}, '
                    f'found {[t for t, _ in candidates] or "none"} among {topics}')
    return candidates[0]


def read_poses(path: os.PathLike) -> Tuple[np.ndarray, np.ndarray, str]:
    """The recorded stylus poses: (stamps [ns] (n,), positions [m] (n, 3), frame id).

    Sorted by stamp; a repeated stamp keeps its first message.

    Raises:
        ValueError: see the module docstring.
    """
    try:
        from mcap.exceptions import McapError
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory
    except ImportError as exc:   # the 'bag' extra
        raise ValueError(f'reading bags needs the mcap and mcap-ros2-support packages '
                         f'({exc}): pip install "deformable_haptics[bag]"') from None
    stamps: List[int] = []
    positions: List[Tuple[float, float, float]] = []
    frames = set()
    for file in bag_mcap_files(path):
        try:
            with open(file, 'rb') as stream:
                reader = make_reader(stream, decoder_factories=[DecoderFactory()])
                summary = reader.get_summary()
                if summary is None:
                    raise _fail(path, f'{file.name} has no summary (the recorder did not '
                                'close it); re-record the run')
                topic, _ = _pose_channel(summary, path)
                for _, _, _, msg in reader.iter_decoded_messages(topics=[topic]):
                    stamps.append(msg.header.stamp.sec * 1_000_000_000
                                  + msg.header.stamp.nanosec)
                    p = msg.pose.position
                    positions.append((p.x, p.y, p.z))
                    frames.add(msg.header.frame_id)
        except ValueError:
            raise
        except (McapError, OSError, EOFError, KeyError, IndexError, UnicodeDecodeError,
                AttributeError, TypeError) as exc:
            raise _fail(path, f'{file.name} is not a readable MCAP file '
                        f'({type(exc).__name__}: {exc}); re-record the run') from None
    if len(frames) > 1:
        raise _fail(path, f'the poses are in several frames {sorted(frames)}; record one '
                    'bridge at a time')
    t = np.array(stamps, dtype=np.int64)
    x = np.array(positions, dtype=float).reshape(-1, 3)
    order = np.argsort(t, kind='stable')
    t, x = t[order], x[order]
    keep = np.ones(t.shape[0], dtype=bool)
    keep[1:] = np.diff(t) > 0
    return t[keep], x[keep], (frames.pop() if frames else '')


def load_pose_trajectory(path: os.PathLike, *, frame_id: Optional[str] = None
                         ) -> ReplayTrajectory:
    """The mock replay trajectory of a bag: positions against stamps - first stamp [s].

    Args:
        path: bag directory or .mcap file.
        frame_id: if given, the frame the poses must be in (the bridge's device frame).

    Raises:
        ValueError: see the module docstring; also poses in another frame than
            ``frame_id``.
    """
    stamps, positions, frame = read_poses(path)
    if stamps.shape[0] < 2:
        raise _fail(path, f'holds {stamps.shape[0]} {POSE_TOPIC_SUFFIX} messages; a replay '
                    'needs at least 2')
    if frame_id is not None and frame != frame_id:
        raise _fail(path, f'the poses are in frame {frame!r}, not the device frame '
                    f'{frame_id!r}')
    if not np.isfinite(positions).all():
        raise _fail(path, 'a recorded position is NaN or inf')
    return ReplayTrajectory(time_s=(stamps - stamps[0]) * 1e-9, position_m=positions)
