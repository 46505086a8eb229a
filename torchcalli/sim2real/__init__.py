"""Sim-to-real diagnosis: where, why and by how much the written character differs.

Given what the optimiser simulated for a character and a scan of what the robot
(or the simulated twin world) really wrote, :mod:`~torchcalli.sim2real.scan` reads
the scan as ink, :mod:`~torchcalli.sim2real.registration` registers it onto the
simulation, :mod:`~torchcalli.sim2real.gap` measures the gap per character,
stroke, stroke part and along each stroke's width and
:mod:`~torchcalli.sim2real.charts` draws it; :mod:`~torchcalli.sim2real.fit`
fits the candidate effects of :mod:`torchcalli.effects` through the batched
model (:mod:`~torchcalli.sim2real.model`) and selects those that explain it;
:func:`~torchcalli.sim2real.diagnose.diagnose` does all of it for one scan,
:mod:`~torchcalli.sim2real.decompose` for several, :mod:`~torchcalli.sim2real.report`
writes the result.
"""
