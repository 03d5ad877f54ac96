"""Which backend ros_runtime uses (pure; decided once at import)."""
import importlib.util
from typing import Mapping, Optional

ENV_VAR = 'DEFORMABLE_HAPTICS_BACKEND'
RCLPY = 'rclpy'
CYCLONEDDS = 'cyclonedds'


def choose_backend(environ: Mapping[str, str], *, rclpy_available: Optional[bool] = None) -> str:
    """'rclpy' when rclpy is importable, else 'cyclonedds'; the env var can force either.

    Args:
        environ: the process environment (reads DEFORMABLE_HAPTICS_BACKEND:
            unset/'auto', 'rclpy' or 'cyclonedds').
        rclpy_available: override the import check (for tests).

    Raises:
        ValueError: unknown value of the variable.
        ImportError: 'rclpy' forced but rclpy is not importable.
    """
    wanted = environ.get(ENV_VAR, '').strip().lower()
    if rclpy_available is None:
        rclpy_available = importlib.util.find_spec('rclpy') is not None
    if wanted in ('', 'auto'):
        return RCLPY if rclpy_available else CYCLONEDDS
    if wanted == CYCLONEDDS:
        return CYCLONEDDS
    if wanted == RCLPY:
        if not rclpy_available:
            raise ImportError(f'{ENV_VAR}=rclpy but rclpy is not importable: source a ROS 2 '
                              'Jazzy install, or unset the variable to use Cyclone DDS')
        return RCLPY
    raise ValueError(f'{ENV_VAR}={wanted!r}: expected auto, rclpy or cyclonedds')
