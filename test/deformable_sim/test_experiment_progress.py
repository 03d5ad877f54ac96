"""Long experiments say how far they are: a progress line per case on stderr, stdout the report."""
import re

from deformable_sim.experiments.__main__ import main

LINE = re.compile(r'^\[refinement (\d+)/(\d+) +(\d+)%\] (.+): .+ '
                  r'\| (elapsed .+, ETA .+|total .+)$')


def test_refinement_writes_a_progress_line_per_case(tmp_path, capsys):
    rc = main(['refinement', '--out', str(tmp_path), '--quick', '--shapes', 'irregular_sphere',
               '--modes', 'node', 'patch', '--schemes', 'A', 'C', '--forces', '0.001', '0.002',
               '--duration', '0.05'])
    assert rc == 0
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.startswith('[refinement')]
    # 2 modes x 2 schemes, then the diagnostics.
    assert len(lines) == 5, captured.err
    parsed = [LINE.match(line) for line in lines]
    assert all(parsed), lines
    assert [int(m.group(1)) for m in parsed] == [1, 2, 3, 4, 5]
    assert {int(m.group(2)) for m in parsed} == {5}
    assert [m.group(4) for m in parsed] == [
        'irregular_sphere node A', 'irregular_sphere node C', 'irregular_sphere patch A',
        'irregular_sphere patch C', 'irregular_sphere diagnostics']
    assert parsed[-1].group(3) == '100' and parsed[-1].group(5).startswith('total')
    assert 'ETA' in lines[0]
    assert '[refinement' not in captured.out          # the report stays clean
