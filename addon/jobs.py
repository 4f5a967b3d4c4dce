"""Worker-thread runtime for Limber's long jobs.

A job has three parts, split by thread:

- ``prepare(context)`` on Blender's main thread reads the scene into plain
  numpy arrays (bpy is not thread-safe, so nothing on the worker touches it);
- ``compute(inputs, job)`` on a worker thread calls into ``limber_core``,
  which releases the GIL, so Blender's UI keeps drawing while the Rust core
  runs; the ``limber_core.Job`` handle carries progress, warnings and the
  cancel flag across threads;
- ``finish(context, result)`` back on the main thread writes native data.

``LimberJobOperator`` turns that split into an operator: ``execute()`` runs
the three parts in a row (background mode: no timers fire there, and
``INVOKE_DEFAULT`` runs ``execute``), ``invoke()`` runs ``compute`` on a
worker with a modal timer, the window manager's progress bar, a status-bar
message and Esc to cancel. Warnings the core recorded are replayed with
``self.report``. With ``bl_options = {'UNDO'}`` one undo step reverts the
whole job; pipelines leave ``REGISTER`` out, so no Adjust Last Operation
panel re-runs minutes of work synchronously on every tweak (their options
live in the Limber tab instead).

The source object is protected while the job runs: ``prepare`` stores a
``result_copy.SourceGuard`` (``SourceGuards`` for several sources) in
``self.source_guard``; the modal loop polls
it on every timer tick and cancels the worker as soon as the source is
deleted (the job then reports that, as an error, instead of "cancelled"),
and the write-back checks it in full (``result_copy.write_onto_copy``), so
a source deleted, replaced or edited meanwhile is reported and nothing is
written.

The native module is loaded through ``native``: where it is missing or
broken, the operator reports ``native.problem()`` (what is wrong, how to
fix it) and cancels, never a traceback.
"""

import threading
import time

import bpy

from . import native

_POLL_SECONDS = 0.1


class WorkerJob:
    """Runs ``compute(inputs, job)`` on a daemon thread.

    Thread-safe polling: ``done`` and ``progress()`` may be read from the
    main thread at any time; ``result`` and ``error`` are set once, before
    ``done`` becomes true (the thread's ``Event`` orders the writes).
    """

    def __init__(self, compute, inputs, core_job):
        self._compute = compute
        self._inputs = inputs
        self.core_job = core_job
        self.result = None
        self.error = None
        self.started = None
        self._finished = threading.Event()
        self._thread = threading.Thread(target=self._run, name="limber-job", daemon=True)

    def start(self):
        self.started = time.perf_counter()
        self._thread.start()
        return self

    def _run(self):
        try:
            self.result = self._compute(self._inputs, self.core_job)
        except BaseException as error:  # handed to the main thread, never lost
            self.error = error
        finally:
            self._inputs = None
            self._finished.set()

    @property
    def done(self):
        return self._finished.is_set()

    def wait(self, timeout=None):
        """Blocks until the worker ends (or `timeout` seconds); True if it ended."""
        return self._finished.wait(timeout)

    def cancel(self):
        self.core_job.cancel()

    def progress(self):
        """(stage, fraction) of the running core call."""
        return self.core_job.progress()


def _core():
    # Imported lazily: the wheel's module lives in the extensions' shared
    # site-packages, which Blender adds to sys.path when the add-on enables.
    # Raises native.NativeModuleError (a message, no traceback) where it
    # cannot be loaded.
    return native.core()


class LimberJobOperator:
    """Mixin for operators that run one core job; subclasses define
    ``prepare``, ``compute`` and ``finish`` (see the module docstring)."""

    _worker = None
    _timer = None
    # A result_copy.SourceGuard of the job's source, set by prepare().
    source_guard = None
    # Why the modal loop cancelled the worker (the source was deleted), or None.
    _source_lost = None

    # Subclasses define prepare(context) -> inputs, compute(inputs, job) ->
    # result and finish(context, result) -> summary text or None.

    def _replay_warnings(self, core_job):
        for message in core_job.warnings():
            self.report({"WARNING"}, message)

    def _fail(self, error):
        if isinstance(error, native.NativeModuleError):
            self.report({"ERROR"}, str(error))
            return {"CANCELLED"}
        try:
            cancelled = isinstance(error, _core().Cancelled)
        except native.NativeModuleError:
            cancelled = False
        if cancelled:
            self.report({"WARNING"}, "Limber: cancelled")
            return {"CANCELLED"}
        self.report({"ERROR"}, f"Limber: {error}")
        return {"CANCELLED"}

    def _complete(self, context, core_job, result):
        self._replay_warnings(core_job)
        try:
            summary = self.finish(context, result)
        except Exception as error:  # writeback rolled itself back; say why
            return self._fail(error)
        if summary:
            self.report({"INFO"}, summary)
        return {"FINISHED"}

    def execute(self, context):
        try:
            core_job = _core().Job()
        except native.NativeModuleError as error:
            return self._fail(error)
        try:
            inputs = self.prepare(context)
            result = self.compute(inputs, core_job)
        except Exception as error:
            self._replay_warnings(core_job)
            return self._fail(error)
        return self._complete(context, core_job, result)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        return self.start_modal(context)

    def start_modal(self, context):
        """Reads the scene, starts the worker and the modal timer."""
        self._source_lost = None
        try:
            core = _core()
            inputs = self.prepare(context)
        except Exception as error:
            return self._fail(error)
        self._worker = WorkerJob(self.compute, inputs, core.Job()).start()
        wm = context.window_manager
        self._timer = wm.event_timer_add(_POLL_SECONDS, window=context.window)
        wm.progress_begin(0, 1000)
        wm.modal_handler_add(self)
        self._status(context, "starting")
        return {"RUNNING_MODAL"}

    def _status(self, context, text):
        workspace = getattr(context, "workspace", None)
        if workspace is not None:
            workspace.status_text_set(f"Limber {self.bl_label}: {text} (Esc to cancel)")

    def _cleanup(self, context):
        wm = context.window_manager
        if self._timer is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        workspace = getattr(context, "workspace", None)
        if workspace is not None:
            workspace.status_text_set(None)

    def modal(self, context, event):
        worker = self._worker
        if worker is None:
            return {"CANCELLED"}
        if event.type == "ESC" and event.value == "PRESS" and not worker.done:
            worker.cancel()
            self._status(context, "cancelling")
        if event.type != "TIMER" and not worker.done:
            return {"PASS_THROUGH"}
        if not worker.done and self._source_lost is None and self.source_guard is not None:
            self._source_lost = self.source_guard.lost()
            if self._source_lost is not None:  # no use computing for nothing
                worker.cancel()
        if not worker.done:
            stage, fraction = worker.progress()
            context.window_manager.progress_update(int(1000 * fraction))
            lost = self._source_lost is not None
            self._status(context, "source deleted, cancelling" if lost else f"{stage} {100 * fraction:.0f}%")
            return {"RUNNING_MODAL"}
        self._cleanup(context)
        self._worker = None
        if self._source_lost is not None:
            self._replay_warnings(worker.core_job)
            self.report({"ERROR"}, f"Limber: {self._source_lost} while the job ran; nothing was written")
            return {"CANCELLED"}
        if worker.error is not None:
            self._replay_warnings(worker.core_job)
            return self._fail(worker.error)
        return self._complete(context, worker.core_job, worker.result)

    def cancel(self, context):
        # Blender calls this when the operator is cancelled from outside
        # (file load, window closed): stop the worker and wait for it.
        worker = self._worker
        if worker is not None:
            worker.cancel()
            worker.wait(10.0)
        self._cleanup(context)
        self._worker = None
