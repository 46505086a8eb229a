"""The writing twin: a stand-in for the real world that writes a run's character.

It executes the run's robot writing program and returns what a scanner would
see, with each unmodelled effect switchable (``conf/twin/``), one module each:
``arm`` (the joint trajectory executed on a simulated Panda), ``placement``
(the true paper plane), ``bristles`` (a bristle-level brush), ``ink`` (a
reservoir that empties), ``paper`` (wet ink spreads, paper grain) and ``scan``
(blur, noise, gamma, misregistration). ``marks`` is the brush when the hairs are
not simulated: the model's own. ``python scripts/write_twin.py run_dir=DIR
twin=PRESET`` writes ``DIR/twin/<preset>/``.
"""

from torchcalli.twin.world import EFFECTS, TwinConfig, TwinScan, as_twin_config, write_twin

__all__ = ["EFFECTS", "TwinConfig", "TwinScan", "as_twin_config", "write_twin"]
