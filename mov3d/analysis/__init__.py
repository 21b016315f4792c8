"""The analysis of evaluations: what ``mov3d eval``, ``eval-table``, ``results`` and ``probe`` write.

- ``evaluation``: the ``mov3d eval`` command (policies, baselines, settings on ``mov3d.sim``'s episode drivers, then
  its outputs);
- ``outcomes``: per-episode outcomes (results.json written and read back, policy identity, pairing by episode);
- ``significance``: Wilson intervals, the paired t-test over training seeds, power and the minimal detectable
  difference;
- ``eval_tables``, ``perturbation_tables``: every table of one or several evaluations;
- ``visibility``: how much of the policy's input a perturbation changes (``eval-table --pixels``);
- ``perturbation_figure``: perturbations.png;
- ``probe``: ``mov3d probe``, a linear probe of frozen encoders on scenes rendered as the policy sees them.
"""
