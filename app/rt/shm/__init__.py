"""The shared-memory segment between the control process (one writer) and its readers.

A file in /dev/shm mapped by every process (not multiprocessing.shared_memory, whose
resource tracker unlinks a segment when any attached reader exits). Layout, all
little-endian and 64-byte aligned, described in a JSON header so readers need no code
changes when it grows:

    header   magic, schema version, writer pid and boot time, heartbeat, head index
    state    seqlock record: the loop's status (mode, fault, plan, command acks)
    stats    seqlock record: timing statistics
    ring     CAPACITY slots of (sequence, sample): the last ~16 s of 2 kHz samples
    mailbox  command slots written by clients (under a file lock), read by the loop
    acks     one acknowledgement per mailbox slot

The sections are one table, the class attributes of `layout.Sections`: the layout, the JSON
header, the numpy views (`seg.ring`, `writer.mailbox`...) and close() all read it, so a new
section is one line. Every word inside a row has an IntEnum (HeaderWord, MailWord, AckWord, RunWord) and
every status stored in one too (PlanStatus, RunKind, RunStatus, AckStatus); the JSON header
carries their names. Python on the tick path keeps enum lookups out of the tick (an attribute
lookup on an IntEnum costs as much as the numpy store it indexes).

Torn reads are impossible: a ring slot's sequence is set to BUSY before its sample is
written and to the sample's index after, and every numpy assignment below is a separate
C call, so the stores reach memory in program order (x86-64 keeps store order); readers
check the sequence before and after copying. The writer never waits on a reader.

The package by role: `layout` (words, fields, codes, the section table: pure description),
`segment` (a mapped file, its creation, the seqlock read, the writer's liveness, the mailbox's
lock), `writer` (the control process's end), `reader` (everyone else's), `ring` (the compiled
append and record write, shared with app.rt.fastloop). Its users name everything through `shm`;
each name loads its module on first use (a reader never loads the writer's compiled ring).
"""

import lazy_loader

# The names and where they come from are the stub's (__init__.pyi, which type checkers read).
__getattr__, __dir__, __all__ = lazy_loader.attach_stub(__name__, __file__)
