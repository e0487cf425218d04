"""Long solver work off Blender's main thread: a worker job and the modal operator loop around it.

The solver is pure NumPy/SciPy and never touches Blender data, so it can run in a thread while
the UI stays live: the operator gathers plain arrays/dicts on the main thread, a
:class:`WorkerJob` computes, and the result is applied on the main thread when the worker ends.
:class:`ModalJobOperator` is the modal part shared by ``epipole.solve`` and
``epipole.bake_texture``: a timer updates the progress bar and the status text, Esc or right-click
cancels (the solver polls ``cancel()`` and raises ``Cancelled``). In background mode (scripts,
tests) operators run ``execute()`` in the calling thread instead: ``'INVOKE_DEFAULT'`` cannot go
modal there.
"""

import threading


def _solver():
    from .. import solver

    return solver


def run_in_place(op, context, what, work):
    """``work(progress)`` in the calling thread (``execute()``: scripts, background mode) with the
    window manager's progress bar. Returns its result, or None after reporting the error on
    ``op``: an ``EpipoleError`` / ``SolverError`` by its message (it names the photo or point),
    anything else as "the <what> failed unexpectedly" - a report, never a traceback."""
    from .errors import EpipoleError

    solver = _solver()
    wm = context.window_manager
    wm.progress_begin(0, 1000)
    try:
        return work(lambda fraction, _message="": wm.progress_update(int(1000 * fraction)))
    except (EpipoleError, solver.SolverError) as exc:
        op.report({"ERROR"}, str(exc))
    except Exception as exc:  # noqa: BLE001 -- a report, never a traceback, for the artist
        op.report({"ERROR"}, f"the {what} failed unexpectedly: {type(exc).__name__}: {exc}")
    finally:
        wm.progress_end()
    return None


class WorkerJob:
    """``work(progress, cancel) -> result`` in a daemon thread.

    ``progress(fraction, message)`` updates :attr:`fraction` and :attr:`message`; ``cancel()``
    returns True once :meth:`cancel` was called. After the thread ends, :attr:`result` or
    :attr:`error` (the exception it raised) is set.
    """

    def __init__(self, work, name="epipole-job"):
        self.fraction, self.message = 0.0, "starting"
        self.result, self.error = None, None
        self._work_fn = work
        self._cancel = False
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)

    def _progress(self, fraction, message=""):
        self.fraction, self.message = float(fraction), str(message)

    def _work(self):
        try:
            self.result = self._work_fn(self._progress, lambda: self._cancel)
        except Exception as exc:  # noqa: BLE001 -- handed to the main thread and reported there
            self.error = exc

    def start(self):
        self._thread.start()

    def cancel(self):
        self._cancel = True

    @property
    def cancelled(self):
        return self._cancel

    @property
    def running(self):
        return self._thread.is_alive()

    def wait(self, timeout=None):
        self._thread.join(timeout)

    def failed(self, op, what):
        """Report a cancelled or failed job on ``op`` and return ``{'CANCELLED'}``; None if the job
        succeeded. ``what`` names the work in the messages ("solve", "bake")."""
        solver = _solver()
        if isinstance(self.error, solver.Cancelled):
            op.report({"WARNING"}, f"{what} cancelled; the scene is unchanged")
        elif isinstance(self.error, solver.SolverError):
            op.report({"ERROR"}, str(self.error))
        elif self.error is not None:
            op.report({"ERROR"}, f"the {what} failed unexpectedly: {type(self.error).__name__}: {self.error}")
        else:
            return None
        return {"CANCELLED"}


class ModalJobOperator:
    """Mixin for an operator whose ``invoke`` starts a :class:`WorkerJob` with :meth:`run_modal`;
    when the job ends, :meth:`job_finished` (the operator's) applies it and returns the set."""

    job_verb = "working"

    def run_modal(self, context, job):
        self._job = job
        wm = context.window_manager
        wm.progress_begin(0, 1000)
        self._timer = wm.event_timer_add(0.1, window=context.window)
        wm.modal_handler_add(self)
        job.start()
        return {"RUNNING_MODAL"}

    def _end(self, context):
        wm = context.window_manager
        wm.event_timer_remove(self._timer)
        wm.progress_end()
        context.workspace.status_text_set(None)

    def modal(self, context, event):
        job = self._job
        if event.type in {"ESC", "RIGHTMOUSE"} and event.value == "PRESS":
            job.cancel()
        if event.type != "TIMER":
            return {"RUNNING_MODAL"}
        if job.running:
            context.window_manager.progress_update(int(1000 * job.fraction))
            verb = "cancelling" if job.cancelled else self.job_verb
            context.workspace.status_text_set(f"Epipole: {verb}: {job.message} ({100 * job.fraction:.0f} %)"
                                              "  Esc: cancel")
            return {"RUNNING_MODAL"}
        self._end(context)
        return self.job_finished(context, job)

    def job_finished(self, context, job):
        raise NotImplementedError
