"""Errors raised by the solver.

Every public function raises a subclass of :class:`SolverError` whose message names the
cause and what to do about it, so that the add-on can show it to an artist unchanged.
"""


class SolverError(Exception):
    """Base class of every error the solver raises on purpose."""


class InvalidInput(SolverError, ValueError):
    """Input of the wrong shape or type, or with NaN / infinite values."""


class NotEnoughData(SolverError):
    """Fewer points, marks or views than the method needs."""


class DegenerateInput(SolverError):
    """Input that does not determine a unique answer (collinear, coplanar, coincident...)."""


class CheiralityError(DegenerateInput):
    """Points that end up behind the cameras that see them."""


class Cancelled(SolverError):
    """The caller's cancel() callback asked the solver to stop."""
