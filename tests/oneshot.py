"""`httpx.get` / `httpx.post` on the process's TLS context (client.api.tls_context).

httpx's module functions build a Client, and with it load the CA bundle (about 40-50 ms
of CPU here), for every request; these send one request on a fresh connection, as they
do, without that.
"""

from __future__ import annotations

from typing import Any

import httpx

from client.api import http_client


def get(url: str, **kwargs: Any) -> httpx.Response:
    with http_client() as http:
        return http.get(url, **kwargs)


def post(url: str, **kwargs: Any) -> httpx.Response:
    with http_client() as http:
        return http.post(url, **kwargs)
