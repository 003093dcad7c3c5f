"""Datasets: create, list, get, summary."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from sqlalchemy.orm import Session

from server.api.common import require_json
from server.db import get_session
from server.store import datasets as store
from shared.schemas import DatasetIn, DatasetOut, DatasetSummary

router = APIRouter(tags=["datasets"])


@router.post(
    "/datasets",
    status_code=201,
    dependencies=[Depends(require_json)],
    responses={409: {"description": "the name exists"}},
)
def create_dataset(request: DatasetIn, session: Session = Depends(get_session)) -> DatasetOut:
    return store.create_dataset(session, request)


@router.get("/datasets")
def list_datasets(session: Session = Depends(get_session)) -> list[DatasetOut]:
    return store.list_datasets(session)


@router.get("/datasets/{name}")
def get_dataset(name: str, session: Session = Depends(get_session)) -> DatasetOut:
    return store.get_dataset(session, name)


@router.get("/datasets/{name}/summary")
def dataset_summary(name: str, session: Session = Depends(get_session)) -> DatasetSummary:
    return store.dataset_summary(session, name)
