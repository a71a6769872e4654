"""Run an SSP archive in libcosim (the Open Simulation Platform's C++ master), for comparisons with ours."""

import numpy as np


def run_libcosim(ssp, duration, component, reals, booleans=(), step=1e-3):
    """Simulate ``ssp`` for ``duration`` seconds at ``step`` and return ``component``'s signals.

    Returns
    -------
    series : dict
        ``name -> (steps, values)`` for every name in ``reals``: libcosim's sample ``n`` is the
        output after ``n`` steps (time ``n h``).
    last : dict
        ``name -> bool``, the final values of ``booleans``.
    """
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    log_output_level(CosimLogLevel.ERROR)
    ex = CosimExecution.from_ssp_file(str(ssp), step_size=int(round(step * 1e9)))  # ns
    obs, last = CosimObserver.create_time_series(), CosimObserver.create_last_value()
    ex.add_observer(obs)
    ex.add_observer(last)
    d = ex.slave_index_from_instance_name(component)
    refs = {v.name.decode(): v.reference for v in ex.slave_variables(d)}
    for name in reals:
        obs.start_time_series(d, refs[name], CosimVariableType.REAL)
    assert ex.simulate_until(int(round(duration * 1e9)))
    n = int(round(duration / step))
    series = {}
    for name in reals:
        _, steps, values = obs.time_series_real_samples(d, refs[name], 0, n + 2)
        series[name] = (list(steps), np.asarray(values))
    flags = last.last_boolean_values(d, [refs[b] for b in booleans]) if booleans else []
    return series, dict(zip(booleans, map(bool, flags), strict=True)), ex.num_slaves()
