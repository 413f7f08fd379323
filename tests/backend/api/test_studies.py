"""The Studies routes on a studies folder of their own (``UGARL_STUDIES_DIR``)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from tests.support.app import app_client
from worker.study.model import STUDIES_DIR
from worker.study.registration import record_path


def test_the_server_reads_the_registration_of_its_own_studies_folder(tmp_path: Path) -> None:
    """A server whose studies folder is outside any repository (as in the image) reports the
    recorded registration of that folder's study, not "not in the repository"."""
    shutil.copytree(STUDIES_DIR, tmp_path / "studies")
    with app_client(tmp_path / "srv", studies_dir=tmp_path / "studies") as client:
        resp = client.get("/studies/paper", params={"only": "fig3a", "seeds": "5:6"})
        assert resp.status_code == 200, resp.text
        reg = resp.json()["registration"]
    recorded = json.loads(record_path(STUDIES_DIR / "paper.toml").read_text())
    assert reg["source"] == "record" and reg["error"] is None, reg
    assert reg["commit"] == recorded["commit"]
