"""Idempotency keys: a write's first answer, stored in the write's own transaction.

`POST /datasets/{name}/episodes` and `POST /jobs` take an `Idempotency-Key` header. The
first request with a key stores, beside what it writes and in the same transaction, a
row with the key, the route and dataset it applies to, the sha256 of its body and its
answer (status and JSON bytes): a crash leaves both or neither. A later request with the
key gets that answer back and writes nothing; one with another body (or another route or
dataset) is refused with 422 naming the header. Refused requests store no key, so their
resend is checked afresh.

Racing requests with one key end with one write: on SQLite the write lock serialises
them and the later one finds the key inside its own write transaction; on Postgres a
loser that passed that check blocks on the key's unique index until the winner commits,
then fails with a unique violation, rolls back everything it wrote and answers with the
winner's answer.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass

from sqlalchemy import insert, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.errors import Conflict, Invalid
from server.store.tables import MAX_KEY_LENGTH as MAX_KEY_LENGTH  # the header's, the column's
from server.store.tables import IdempotencyKey, idempotency_keys_table, utc_now

HEADER = "Idempotency-Key"
KEY_PATTERN = r"^[\x21-\x7e]+$"
"""Visible ASCII, no spaces: a uuid4 (what PandrClient sends) and any usual token fit."""
EPISODES_ROUTE = "POST /datasets/{name}/episodes"
JOBS_ROUTE = "POST /jobs"


@dataclass(frozen=True)
class Claim:
    """What a request with a key claims: that key, for this route, target and body."""

    key: str
    route: str
    target: str | None
    request_sha256: str

    @classmethod
    def of(cls, key: str | None, route: str, target: str | None, body: bytes) -> Claim | None:
        """The claim of a request; None without a key (no idempotency asked)."""
        if key is None:
            return None
        return cls(key, route, target, hashlib.sha256(body).hexdigest())


@dataclass(frozen=True)
class Answer:
    """An answer to send: its status and JSON body. `replayed`: the stored first answer
    of the request's key, nothing written this time."""

    status: int
    content: bytes
    replayed: bool = False


def find_answer(session: Session, claim: Claim) -> Answer | None:
    """The stored answer of `claim`'s key, None if the key is new; 422 if the key was
    first used for another request."""
    row = session.scalar(select(IdempotencyKey).where(IdempotencyKey.key == claim.key))
    if row is None:
        return None
    if row.route != claim.route or row.target != claim.target:
        first = row.route if row.target is None else f"{row.route} of dataset {row.target!r}"
        raise Invalid(
            f"{HEADER}: this key was first used for another request ({first}); "
            "send a new key with each new request"
        )
    if row.request_sha256 != claim.request_sha256:
        raise Invalid(
            f"{HEADER}: this key was first used with another request body; "
            "send a new key with each new request"
        )
    return Answer(row.status, row.answer.encode(), replayed=True)


def write_once(session: Session, claim: Claim | None, write: Callable[[], Answer]) -> Answer:
    """Open a write transaction, run `write` in it (it adds rows, returns the answer) and
    commit; with a claim, the key and the answer are stored in the same transaction, and
    a key answered meanwhile (by a racing request) returns its answer with nothing
    written. The session must have no transaction open (see server.db.begin_write)."""
    begin_write(session)
    if claim is not None:
        earlier = find_answer(session, claim)
        if earlier is not None:
            session.rollback()
            return earlier
    answer = write()
    if claim is not None:
        try:
            record(session, claim, answer)
        except IntegrityError:
            session.rollback()  # the winner's key is committed: drop what this one wrote
            return _winners_answer(session, claim)
    session.commit()
    return answer


def record(session: Session, claim: Claim, answer: Answer) -> None:
    """Insert the key's row in the session's open write transaction. On Postgres, while
    another transaction holds an uncommitted row with the key, this waits for it to end;
    a key committed by then raises IntegrityError (the unique constraint)."""
    session.execute(
        insert(idempotency_keys_table).values(
            key=claim.key,
            route=claim.route,
            target=claim.target,
            request_sha256=claim.request_sha256,
            status=answer.status,
            answer=answer.content.decode(),
            created=utc_now(),
        )
    )


def _winners_answer(session: Session, claim: Claim) -> Answer:
    winner = find_answer(session, claim)
    session.rollback()
    if winner is None:  # the row went away again (not done by pandr itself): try again
        raise Conflict(f"{HEADER}: another request with this key was being answered; retry it")
    return winner
