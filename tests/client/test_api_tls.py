"""The one TLS context every client of a process shares (client.api.tls_context)."""

from __future__ import annotations

import ssl

from client.api import http_client, tls_context


def test_the_shared_context_verifies_certificates_and_host_names() -> None:
    context = tls_context()
    assert context is tls_context()
    assert context.verify_mode == ssl.CERT_REQUIRED
    assert context.check_hostname
    assert context.cert_store_stats()["x509_ca"] > 0, "no CA certificate loaded"


def test_http_client_passes_its_arguments_on() -> None:
    with http_client(base_url="http://127.0.0.1:9", timeout=1.5) as http:
        assert str(http.base_url) == "http://127.0.0.1:9"
        assert http.timeout.read == 1.5
