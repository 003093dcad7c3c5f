"""Store errors; the app answers each with its status code and the message as `detail`.

Messages start with the field they are about, e.g. "episodes[3].policy: unknown policy 9".
"""

from __future__ import annotations


class StoreError(Exception):
    status_code = 400


class NotFound(StoreError):
    status_code = 404


class Conflict(StoreError):
    status_code = 409


class Invalid(StoreError):
    status_code = 422
