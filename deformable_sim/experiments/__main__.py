"""Dispatch ``python -m deformable_sim.experiments NAME --out DIR [options]``."""
import sys

USAGE = ('usage: python -m deformable_sim.experiments {gravity,force,refinement} --out DIR '
         '[options]\n'
         '  gravity     paper Figures 7-8: volume variation under gravity, schemes A, B, C\n'
         '  force       paper Figure 9: mean volume variation under a constant nodal force\n'
         '  refinement  paper Figure 6: response of a node before and after local refinement\n')


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ('-h', '--help'):
        sys.stdout.write(USAGE)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name in ('gravity', 'force'):
        from .paper import main as run
        return run(name, rest)
    if name == 'refinement':
        from .refinement import main as run
        return run(rest)
    sys.stderr.write(f'unknown experiment {name!r}\n' + USAGE)
    return 2


if __name__ == '__main__':
    sys.exit(main())
