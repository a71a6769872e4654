"""Plant-swap validation: does the diagnoser still isolate every fault on another plant?

(work in progress)
"""

from .exceptions import ScenarioError
from .simulation import Scenario, parse_faults

__all__ = ["standard_campaign", "PAIRS", "DEFAULT_SEVERITIES"]

#: The concurrent complete failures of the campaign.
PAIRS = ((1, 2), (1, 3), (2, 3))
#: Severities of the partial failures (loss of effectiveness rho).
DEFAULT_SEVERITIES = (0.5, 0.25)


def standard_campaign(base=None, fault_time=2.0, seeds=(0,), severities=DEFAULT_SEVERITIES):
    """The standard validation campaign.

    Fault-free; each single complete failure; each concurrent pair of complete
    failures; each single partial failure at every severity in ``severities``;
    all at ``fault_time``, for every noise seed in ``seeds``.

    Parameters
    ----------
    base : Scenario, optional
        Everything but the faults and the seed (operating point, duration,
        diagnoser settings); by default the paper's point, 4 s runs.
    fault_time : float
        [s].
    seeds : sequence of int
    severities : sequence of float
        In (0, 1).

    Returns
    -------
    list of (name, Scenario)
    """
    base = base or Scenario(duration=4.0)
    if not base.duration > fault_time:
        raise ScenarioError(f"fault time {fault_time} s must be before the end of the run ({base.duration} s)")
    sets = [("fault-free", (), 1.0)]
    sets += [(f"fault {i}", (i,), 1.0) for i in (1, 2, 3)]
    sets += [(f"fault {i}+{j}", (i, j), 1.0) for i, j in PAIRS]
    sets += [(f"partial {i} rho={rho:g}", (i,), rho) for rho in severities for i in (1, 2, 3)]
    out = []
    for seed in seeds:
        for name, acts, rho in sets:
            label = name if len(seeds) == 1 else f"{name} seed={seed}"
            out.append((label, base.with_(faults=parse_faults(list(acts), fault_time, rho), seed=int(seed))))
    return out
