"""The complete model of the transmission (thesis §3.7, §6.5): the HST equations with the engine
and ground torques, estimated on measured runs and validated by free-run simulation.

Import from the modules; the package imports nothing, so that importing one module does not
load the others (scipy's optimiser, the observer's kernels):

- :mod:`~hstid.complete.inputs`: :class:`GreyBoxInputs`, one run's inputs and measured states;
- :mod:`~hstid.complete.loops`: the loop models (a black-box Td or TL model compiled for the
  time loop, :func:`td_loop_model`; the governor, :class:`GovernorLoopModel`);
- :mod:`~hstid.complete.governor`: the governor Td model and its fit (:func:`fit_governor`);
- :mod:`~hstid.complete.simulation`: free-run simulation (:func:`simulate_greybox`, batches,
  :func:`prepare_greybox`), the timing and initial-state policy;
- :mod:`~hstid.complete.estimation`: the physical parameters by simulation error
  (:class:`GreyBoxSpec`, :func:`estimate_greybox`, :class:`GreyBoxResult`);
- :mod:`~hstid.complete.observer`: the stochastic model and the ground-torque observer
  (extended Kalman filter and smoother, observability);
- :mod:`~hstid.complete.ml`: the physical parameters by maximum likelihood through the observer;
- :mod:`~hstid.complete.runs`: a torque-stage run read into the inputs of each of these;
- :mod:`~hstid.complete.model`: the complete model of a config (:class:`CompleteModel`,
  :func:`estimate_complete_model`, :func:`validate_runs`).

The compiled kernels it runs are in :mod:`hstid.physics.closed_loop`; the stages that read and
write its artifacts are :mod:`hstid.stages.greybox`, :mod:`hstid.stages.validate` and
:mod:`hstid.stages.observe`.
"""

__all__: list[str] = []
