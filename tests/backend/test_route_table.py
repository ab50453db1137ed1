"""The README's route table is the server's: every route is in it, and its lease column is the rule
the route's dependencies enforce (read from the routes themselves, not from a list kept here)."""

from __future__ import annotations

import re
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.routing import APIRoute, APIWebSocketRoute

from backend.main import create_app
from tests.readme import README

UNLISTED = re.compile(r"^(/openapi\.json|/docs|/|/viewer(/.*)?)$")  # the schema, the panel, the 3D view's proxy
RULES = {  # the lease column's first words -> what the route's writes depend on
    "needed": "require_lease",
    "the queue's rule": "require_actor",
    "never refused": "require_stopper",
}


def _calls(dependant: Any, out: set[str]) -> set[str]:
    for d in dependant.dependencies:
        out.add(getattr(d.call, "__name__", ""))
        _calls(d, out)
    return out


def _routes(app: FastAPI) -> dict[tuple[str, str], set[str]]:
    """(method or WS, path with every {param} as {}) -> the names of the dependencies it calls."""
    found: dict[tuple[str, str], set[str]] = {}
    for top in app.routes:
        inner = getattr(top, "original_router", None)  # an included router (FastAPI ≥ 0.16x keeps them whole)
        for r in inner.routes if inner is not None else [top]:
            if isinstance(r, APIRoute | APIWebSocketRoute) and not UNLISTED.match(r.path):
                path = re.sub(r"\{[^}]*\}", "{}", r.path)
                for method in sorted(getattr(r, "methods", None) or {"WS"}):
                    found[(method, path)] = _calls(r.dependant, set())
    return found


def _expand(item: str) -> list[tuple[str, str]]:
    """`PUT\\|DELETE /api/queue/entries/{id}`, `POST /api/queue/pause\\|abort`, `GET /a[/{id}]`,
    `GET /a?x=1\\|2` -> (method, normalised path) pairs."""
    methods, path = item.replace("\\|", "|").split(" ", 1)
    path = path.split("?", 1)[0]
    paths = [path]
    if (m := re.fullmatch(r"(.*)\[(.*)\]", path)) is not None:
        paths = [m[1], m[1] + m[2]]
    out = []
    for p in paths:
        head, _, last = p.rpartition("/")
        for alt in last.split("|"):
            full = re.sub(r"\{[^}]*\}", "{}", f"{head}/{alt}")
            out += [(method, full) for method in methods.split("|")]
    return out


def _table() -> list[tuple[list[tuple[str, str]], str]]:
    text = README.read_text(encoding="utf-8")
    start = text.index("| route | lease (for its writes) | what |")
    rows = []
    for line in text[start:].splitlines()[2:]:
        if not line.startswith("| `"):
            break
        cells = re.split(r"(?<!\\)\|", line)[1:-1]
        routes = [r for item in re.findall(r"`([^`]+)`", cells[0]) for r in _expand(item)]
        rows.append((routes, cells[1].strip()))
    return rows


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> dict[tuple[str, str], set[str]]:
    from app.settings import Settings

    return _routes(create_app(Settings(data_dir=tmp_path_factory.mktemp("routes"))))


def test_every_route_of_the_server_is_in_the_readme_and_every_listed_one_exists(
    served: dict[tuple[str, str], set[str]],
) -> None:
    listed = [r for routes, _ in _table() for r in routes]
    assert len(listed) == len(set(listed)), "a route listed twice"
    assert sorted(set(served) - set(listed)) == [], "routes missing from the README's table"
    assert sorted(set(listed) - set(served)) == [], "routes in the README's table the server does not have"


def test_the_lease_column_is_the_rule_each_route_enforces(served: dict[tuple[str, str], set[str]]) -> None:
    for routes, lease in _table():
        writes = [r for r in routes if r[0] not in ("GET", "WS")]
        if lease == "—":
            assert writes == [], (routes, "a row of reads has a write")
            continue
        assert writes, (routes, "a lease rule for a row without writes")
        rule = next((dep for words, dep in RULES.items() if lease.startswith(words)), None)
        for route in writes:
            deps = served[route]
            if rule is None:  # "no: …": neither the lease nor the queue's rule
                assert lease.startswith("no"), (route, lease)
                assert not deps & {"require_lease", "require_actor"}, (route, lease, deps)
            else:
                assert rule in deps, (route, lease, deps)
        for route in routes:
            if route[0] in ("GET", "WS"):  # a read never needs the lease
                assert "require_lease" not in served[route], route
