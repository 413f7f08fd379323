"""Bodies of the Rerun recording routes."""

from __future__ import annotations

from pydantic import BaseModel, Field


class RecordingOut(BaseModel):
    """A stored recording version (covers episodes < episode)."""

    episode: int
    bytes: int


class ViewerOut(BaseModel):
    """Where the run's recording opens: the viewer on this machine, or a download."""

    viewer: str = Field(description="The Rerun web viewer's origin on this machine.")
    url: str = Field(description="The viewer, already pointing at the run's recording.")
    recording: str = Field(description="Absolute URL of the recording (signed with a token).")
    download: str = Field(description="Path of the recording for a download link.")
    command: str = Field(description="How to open the downloaded file locally.")
    episode: int = Field(description="The recording covers episodes < episode.")
