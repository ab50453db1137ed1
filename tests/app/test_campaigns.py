"""Campaign files and the queue's store: bad files refused whole in one line, the queue's order,
its latched stop and its history, kept across processes (a new store on the same file)."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from app.campaigns.model import MAX_ENTRIES, Campaign, load_campaign, parse_campaign
from app.campaigns.store import QueueStore

OVERNIGHT = """
name: overnight
items:
  - {plan: {kind: step}, controller: pi-mbpi, repeat: 5}
  - {plan: {kind: sine, duration_s: 10}, controller: pid-zn, gains: {Kp: 0.4}}
  - {plan: {kind: open-loop-step}, controller: off}
"""


def test_the_issues_campaign_loads_from_yaml_and_json(tmp_path: Path) -> None:
    yaml_file = tmp_path / "overnight.yaml"
    yaml_file.write_text(OVERNIGHT)
    c = load_campaign(yaml_file)
    assert (c.name, [i.repeat for i in c.items], c.items[1].gains) == ("overnight", [5, 1, 1], {"Kp": 0.4})
    assert c.items[2].controller == "off"  # YAML 1.1 would read `off` as False
    json_file = tmp_path / "overnight.json"
    json_file.write_text(c.model_dump_json())
    assert load_campaign(json_file) == c


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name: x\nitems:\n  - {plan: {kind: stepp}, controller: pi-mbpi}\n", "items.0.plan: Input tag 'stepp'"),
        ("name: x\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi, colour: red}\n",
         "items.0.colour: Extra inputs are not permitted"),
        ("name: x\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi}\n"
         "  - {plan: {kind: step}, controller: pi-mbpi, repeat: -1}\n", "items.1.repeat: Input should be greater"),
        ("name: x\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi, repeat: 2.5}\n", "items.0.repeat:"),
        ("name: x\nitems:\n  - {plan: {kind: sine, duration_s: 1e400}, controller: pi-mbpi}\n",
         "items.0.plan.duration_s:"),
        ("name: x\nitems:\n  - {plan: {kind: step}, controller: off}\n", "items.0: controller: a plan needs"),
        ("name: x\nitems:\n  - {plan: {kind: step}, controller: nope}\n", "items.0.controller:"),
        ("name: x\nitems:\n  - {plan: {kind: open-loop-step}, controller: off, gains: {Kp: 1}}\n", "gains:"),
        ("name: x\nitems: []\n", "items: List should have at least 1 item"),
        ("name: ../etc\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi}\n", "name: String should match"),
        ("items:\n  - {plan: {kind: step}, controller: pi-mbpi}\n", "name: Field required"),
        ("name: x\nitems:\n  - {plan: {kind: step}, controller: pi-mbpi, repeat: 1000}\n" * 1
         + "".join("  - {plan: {kind: step}, controller: pi-mbpi, repeat: 1000}\n" for _ in range(10)),
         f"at most {MAX_ENTRIES} runs"),
        ("name: x\nitems: [\n", "not valid YAML at line"),
        ("- a list\n", "a campaign is a mapping"),
    ],
)  # fmt: skip
def test_a_bad_campaign_file_is_refused_whole_in_one_line_naming_the_item_and_field(
    tmp_path: Path, text: str, message: str
) -> None:
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as exc:
        load_campaign(path)
    assert message in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


@pytest.mark.parametrize(
    ("name", "text", "says"),
    [
        (
            "c.yaml",
            "name: a\nitems:\n  - plan: {kind: step}\n    controller: pid\n    controller: pi-mbpi\n",
            "c.yaml: not valid YAML at line 5: the key 'controller' is given twice",
        ),
        (
            "c.yaml",
            "name: a\nname: b\nitems: [{plan: {kind: step}, controller: pid}]\n",
            "c.yaml: not valid YAML at line 2: the key 'name' is given twice",
        ),
        (
            "c.json",
            '{"name": "a", "items": [{"plan": {"kind": "step", "kind": "sine"}, "controller": "pid"}]}',
            "c.json: not valid JSON: the key 'kind' is given twice",
        ),
    ],
)
def test_a_key_given_twice_is_the_files_error_not_the_last_one_silently(
    tmp_path: Path, name: str, text: str, says: str
) -> None:
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        load_campaign(path)
    assert str(e.value) == f"{tmp_path}/{says}"


def test_unreadable_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"missing\.yaml: cannot be read"):
        load_campaign(tmp_path / "missing.yaml")
    (tmp_path / "bin.yaml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match="not UTF-8"):
        load_campaign(tmp_path / "bin.yaml")


def _campaign(name: str = "c", repeats: tuple[int, ...] = (2, 1)) -> Campaign:
    return parse_campaign({"name": name, "items": [{"plan": {"kind": "step", "duration_s": 1.0 + i},
                                                    "controller": "pi-mbpi", "repeat": r}
                                                   for i, r in enumerate(repeats)]})  # fmt: skip


def test_the_store_queues_items_times_repeats_in_order_and_keeps_it_across_processes(tmp_path: Path) -> None:
    store = QueueStore(tmp_path)
    cid, entries = store.add(_campaign(repeats=(2, 1)), "alice")
    assert [(e.item_index, e.repeat_index, e.status) for e in entries] == [(0, 0, "queued"), (0, 1, "queued"),
                                                                          (1, 0, "queued")]  # fmt: skip
    cid2, _ = store.add(_campaign("second", (1,)), "bob")
    order = [(e.campaign_id, e.item_index) for e in store.entries(("queued",))]
    assert order == [(cid, 0), (cid, 0), (cid, 1), (cid2, 0)]  # a later campaign after what is queued
    first = store.next_queued()
    assert first is not None and store.mark_starting(first.entry_id, "run-1", 111)
    assert not store.mark_starting(first.entry_id, "run-2", 111)  # once only
    second = store.entries(("queued",))[0]
    with pytest.raises(sqlite3.IntegrityError):  # at most one entry is active
        store._set(second.entry_id, ("queued",), status="running")
    again = QueueStore(tmp_path)  # another process: the same queue
    active = again.active()
    assert active is not None and (active.entry_id, active.status, active.run_id, active.control_boot_ns) == (
        first.entry_id, "starting", "run-1", 111)  # fmt: skip
    assert again.mark_running(first.entry_id, plan_run=7) and again.get(first.entry_id).plan_run == 7  # type: ignore[union-attr]
    assert again.finish(first.entry_id, "completed") is None and again.get(first.entry_id).status == "completed"  # type: ignore[union-attr]
    assert store.get(first.entry_id).status == "completed"  # type: ignore[union-attr]
    assert store.active() is None


def test_move_remove_clear_and_requeue(tmp_path: Path) -> None:
    store = QueueStore(tmp_path)
    _, entries = store.add(_campaign(repeats=(1, 1, 1)), "alice")
    a, b, c = (e.entry_id for e in entries)
    assert store.move(c, 0) and [e.entry_id for e in store.entries(("queued",))] == [c, a, b]
    assert store.move(c, 99) and [e.entry_id for e in store.entries(("queued",))] == [a, b, c]
    assert store.move(a, 1) and [e.entry_id for e in store.entries(("queued",))] == [b, a, c]
    assert store.remove(a) and not store.remove(a) and not store.move(a, 0)
    assert store.get(a).status == "removed"  # type: ignore[union-attr]
    first = store.next_queued()
    assert first is not None and first.entry_id == b
    store.mark_starting(b, "r-b", 1)
    store.mark_running(b)
    again = store.finish(b, "aborted", "interrupted", stop="a reason", requeue=True)
    assert again is not None and store.state().stopped == "a reason"  # one transaction
    assert [e.entry_id for e in store.entries(("queued",))] == [again.entry_id, c]  # it runs next
    assert (again.item_index, again.repeat_index, again.run_id) == (1, 0, None)
    assert store.clear() == 2 and store.next_queued() is None
    history = store.entries(("completed", "aborted", "failed", "removed"), newest_first=True)
    assert {e.entry_id for e in history} == {a, b, c, again.entry_id}


def test_a_stop_is_latched_until_cleared_and_survives_a_new_store(tmp_path: Path) -> None:
    store = QueueStore(tmp_path)
    assert store.state().runs
    store.set_state(stopped="item 3 tripped: sensor timeout")
    store.set_state(paused=False)  # unpausing does not clear a stop
    again = QueueStore(tmp_path)
    assert again.state().stopped == "item 3 tripped: sensor timeout" and not again.state().runs
    again.set_state(stopped=None, allowed_by="alice")
    assert store.state().runs and store.state().allowed_by == "alice"
