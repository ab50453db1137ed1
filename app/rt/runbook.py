"""The loop's run bookkeeping: the plan's and the free recording's runs in the segment's runs table.

A run is a span of the ring with its command's text and the gains it ran with; the recorder
turns each into a run file. The control loop (app.rt.loop) says when a plan or a recording
starts and ends; this keeps the counters and indices the state record publishes, and the table.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from app.rt import shm


@dataclass
class RunBook:
    """The runs the loop has entered, and the plan's and the recording's place in the ring."""

    plan_seq: int = 0  # plans started
    plan_status: shm.PlanStatus = shm.PlanStatus.IDLE
    plan_start_index: int = -1
    plan_end_index: int = -1
    plan_run: int = 0  # the plan's run number (0: none yet)
    recording: bool = False
    record_seq: int = 0  # recordings started
    record_start_index: int = -1
    record_end_index: int = -1
    record_run: int = 0
    run_seq: int = 0  # runs entered

    def _begin(
        self,
        w: shm.SegmentWriter,
        kind: shm.RunKind,
        text: npt.NDArray[np.uint8],
        controller: int,
        g: npt.NDArray[np.float64],
        joint: int = 0,
    ) -> int:
        """Enter a run (its metadata is the command's text) in the segment's runs table."""
        self.run_seq += 1
        w.begin_run(self.run_seq, kind, w.head, text, controller, g, joint)
        return self.run_seq

    def start_plan(
        self,
        w: shm.SegmentWriter,
        text: npt.NDArray[np.uint8],
        controller: int,
        g: npt.NDArray[np.float64],
        joint: int = 0,
    ) -> None:
        """A plan on `joint` starts at the next sample: its run opens there."""
        self.plan_seq += 1
        self.plan_status = shm.PlanStatus.RUNNING
        self.plan_start_index = w.head
        self.plan_end_index = -1
        self.plan_run = self._begin(w, shm.RunKind.PLAN, text, controller, g, joint)

    def end_plan(self, w: shm.SegmentWriter, status: shm.PlanStatus, end_run: bool) -> None:
        """The plan ended with `status`; end_run=False leaves its run open (a stop ends it after its ramp).

        A completed plan's last sample is the one before this tick's (ticks run for its duration)."""
        self.plan_status = status
        completed = status == shm.PlanStatus.COMPLETED
        self.plan_end_index = w.head - (1 if completed else 0)
        if end_run:
            run_status = shm.RunStatus.COMPLETED if completed else shm.RunStatus.ABORTED
            w.end_run(self.plan_run, self.plan_end_index, run_status)

    def record(
        self, w: shm.SegmentWriter, on: bool, text: npt.NDArray[np.uint8], controller: int, g: npt.NDArray[np.float64]
    ) -> None:
        """Start (on) or stop a free recording; either again is a no-op."""
        if on and not self.recording:
            self.recording = True
            self.record_seq += 1
            self.record_start_index = w.head
            self.record_end_index = -1
            self.record_run = self._begin(w, shm.RunKind.FREE, text, controller, g)
        elif not on and self.recording:
            self.recording = False
            self.record_end_index = w.head
            w.end_run(self.record_run, w.head, shm.RunStatus.COMPLETED)

    def stop_recording(self) -> int | None:
        """A stopping loop's recording: stopped here, its run (returned) left open for end_aborted."""
        if not self.recording:
            return None
        self.recording = False
        return self.record_run

    def end_aborted(self, w: shm.SegmentWriter, runs: list[int]) -> None:
        """End the runs a stop cut as aborted at the ring's head (after the safe-stop ramp)."""
        end = w.head
        for run in runs:
            w.end_run(run, end, shm.RunStatus.ABORTED)
        if self.plan_run in runs:  # what the state publishes: where the stopped runs ended
            self.plan_end_index = end
        if self.record_run in runs:
            self.record_end_index = end

    def publish(self, v: npt.NDArray[np.float64]) -> None:
        """Write the bookkeeping's fields of the state record into its buffer."""
        st = shm.ST
        v[st["plan_seq"]] = self.plan_seq
        v[st["plan_status"]] = self.plan_status
        v[st["plan_start_index"]] = self.plan_start_index
        v[st["plan_end_index"]] = self.plan_end_index
        v[st["recording"]] = float(self.recording)
        v[st["record_seq"]] = self.record_seq
        v[st["record_start_index"]] = self.record_start_index
        v[st["record_end_index"]] = self.record_end_index
        v[st["run_seq"]] = self.run_seq
        v[st["plan_run"]] = self.plan_run
