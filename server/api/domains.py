"""`GET /domains`: the catalogue `client domains --json` prints."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException

from shared.domains import catalogue_json, get_domain

router = APIRouter(tags=["domains"])


@router.get("/domains")
def list_domains() -> list[dict[str, Any]]:
    return catalogue_json()


@router.get("/domains/{name}")
def get_domain_entry(name: str) -> dict[str, Any]:
    try:
        return get_domain(name).to_json()
    except ValueError as error:
        raise HTTPException(404, str(error)) from None
