"""``python -m benchmarks <name> --out DIR [--quick]``."""
from __future__ import annotations

import importlib
import sys

# name -> (module, one-line description). Modules are imported lazily so that one
# benchmark's optional dependency never breaks another.
BENCHMARKS = {
    'step': ('benchmarks.step', 'step time per integrator and kernel, 642..40962 nodes'),
    'work_precision': ('benchmarks.work_precision',
                       'run time against error per integrator setting; Pareto front'),
    'stability': ('benchmarks.stability', 'stress map: stable / recovered / failed'),
    'skip': ('benchmarks.skip', 'what a scene does not need costs nothing: speedups, errors'),
    'scaling': ('benchmarks.scaling', 'step time vs node count, with peers (Newton, MuJoCo)'),
    'servo': ('benchmarks.servo_loop', '1 kHz haptic servo loop (haptics developer)'),
    'real_meshes': ('benchmarks.real_meshes',
                    'real organ meshes: build, step time, error, volume per scheme and '
                    'integrator'),
    'schemes': ('benchmarks.schemes',
                'schemes A, B, C, C_rigid on real meshes: gravity and press volume, '
                'distributions'),
    'contact_tip': ('benchmarks.contact_tip',
                    'tool pressed on sharp tips and thin parts: force spikes, angle, '
                    'recoveries'),
    'backends': ('benchmarks.backends',
                 'pose rate, acceptance, latency: Cyclone/rclpy pairings side by side'),
    'passivity_delay': ('benchmarks.passivity_delay',
                        'a hand-held device pressing through delayed, jittered replies: '
                        'energy injected, peak force, oscillation, passivity controller '
                        'on/off'),
    'transparency': ('benchmarks.transparency',
                     "rendered force at 1 kHz against the tissue's at the device point: "
                     'error, felt stiffness, 300 Hz staircase, penetration, energy'),
}


def usage() -> str:
    lines = ['usage: python -m benchmarks <name> --out DIR [--quick]', '', 'benchmarks:']
    lines += [f'  {name:15s} {desc}' for name, (_, desc) in BENCHMARKS.items()]
    return '\n'.join(lines)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ('-h', '--help'):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in BENCHMARKS:
        print(f'unknown benchmark {name!r}\n\n{usage()}', file=sys.stderr)
        return 2
    module_name = BENCHMARKS[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            print(f'benchmark {name!r} is not available: module {module_name} does not exist '
                  'yet (the servo-loop benchmark belongs to the haptics developer).',
                  file=sys.stderr)
            return 3
        raise
    return int(module.main(rest) or 0)


if __name__ == '__main__':
    sys.exit(main())
