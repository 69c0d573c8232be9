"""The :class:`Adversary` interface (tabular face).

An adversary turns an SA-MDP (and, for the adaptive kinds, the agent's policy, reward or
value tables) into a kernel nu(s_hat | s) supported on B(s). :meth:`Adversary.attack`
returns the sparse :class:`~neural_samm.samdp.PerturbationKernel`; :meth:`Adversary.kernel`
the dense ``[S, S]`` matrix for small problems. Every kernel an adversary returns is checked
to stay inside B(s).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar

from torch import Tensor

from ..samdp import PerturbationKernel, TabularSAMDP

__all__ = ["Adversary"]


class Adversary(ABC):
    """Base class of every adversary kind.

    Subclasses set ``name`` (the config name) and implement :meth:`_attack`.
    Adaptive kinds read ``policy [S, A]`` (an observation policy), ``reward [S]``,
    ``values [S]`` or ``q [S, A]`` from the keyword arguments of :meth:`attack`.
    """

    name: ClassVar[str] = "adversary"
    #: whether the kernel depends on the agent (policy, reward or value tables)
    adaptive: ClassVar[bool] = False

    def attack(self, samdp: TabularSAMDP, *, policy: Tensor | None = None,
               reward: Tensor | None = None, values: Tensor | None = None,
               q: Tensor | None = None, reward_on: str = "true_state") -> PerturbationKernel:
        """The sparse kernel nu(. | s) of this adversary on ``samdp``."""
        kernel = self._attack(samdp, policy=policy, reward=reward, values=values, q=q,
                              reward_on=reward_on)
        samdp.check_kernel(kernel)
        return kernel

    def kernel(self, samdp: TabularSAMDP, **context) -> Tensor:
        """The dense ``[S, S]`` kernel nu(s_hat | s) (small problems); see :meth:`attack`."""
        return self.attack(samdp, **context).dense()

    @abstractmethod
    def _attack(self, samdp: TabularSAMDP, *, policy, reward, values, q,
                reward_on) -> PerturbationKernel: ...

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


def require(value, what: str, adversary: str):
    """Raise a clear error when an adaptive adversary lacks an input it needs."""
    if value is None:
        raise ValueError(f"the {adversary} adversary needs {what}")
    return value
