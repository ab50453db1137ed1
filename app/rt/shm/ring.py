"""The segment's two write protocols in compiled code: the ring's sample append and the seqlock record.

One implementation for the compiled loop (app.rt.fastloop) and the interpreted writer
(app.rt.shm.writer.SegmentWriter); readers never call it, so they never load numba (drivers.jit defers).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from app.rt.shm.layout import BUSY, HeaderWord
from drivers.jit import jit
from drivers.native import store_fence

Vec = npt.NDArray[np.float64]
IVec = npt.NDArray[np.int64]

# Header words as plain ints: numba freezes them into the machine code.
HEARTBEAT_WORD = int(HeaderWord.HEARTBEAT)
HEARTBEAT_NS_WORD = int(HeaderWord.HEARTBEAT_NS)
HEAD_WORD = int(HeaderWord.HEAD)
CMD_TAIL_WORD = int(HeaderWord.CMD_TAIL)
RECORDER_NEXT_WORD = int(HeaderWord.RECORDER_NEXT)


@jit
def ring_publish(header: IVec, ring_seq: Vec, ring: Vec, row: Vec) -> int:
    """Append one sample to the ring: BUSY, data, sequence, head, in this order (readers check the
    sequence before and after their copy)."""
    i = header[HEAD_WORD]
    j = i & (ring.shape[0] - 1)
    ring_seq[j] = BUSY
    store_fence()
    for c in range(row.shape[0]):
        ring[j, c] = row[c]
    store_fence()
    ring_seq[j] = float(i)
    store_fence()
    header[HEAD_WORD] = i + 1
    return i


@jit
def write_record(rec: Vec, values: Vec) -> None:
    """Seqlock write: odd sequence, values, even sequence."""
    s = rec[0]
    rec[0] = s + 1.0
    store_fence()
    for i in range(1, values.shape[0]):
        rec[i] = values[i]
    store_fence()
    rec[0] = s + 2.0
