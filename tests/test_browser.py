"""One real-browser test: `graspmap demo --serve` loaded by headless Chromium shows the voxels.

The screenshot must have warm (occupied-cell coloured) pixels in the world 3D view; the first
screenshot, taken before the viewer has drawn anything, must not.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from conftest import stop_process

from tools import browser_screenshot as shot

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@pytest.mark.skipif(
    shot.find_chromium() is None,
    reason="chromium not installed (.ci/run installs it: apt-get install -y chromium)",
)
def test_web_viewer_shows_the_voxels(tmp_path: Path) -> None:
    proc, url = shot.start_demo_server(tmp_path)
    try:
        png, count, first = shot.wait_for_voxels(url, timeout_s=150.0)
    finally:
        rc = stop_process(proc)
    (tmp_path / "viewer.png").write_bytes(png)
    assert count >= 300, f"only {count} voxel-coloured pixels in the world view"
    assert first < count  # the page starts empty: the voxels are drawn, not part of the UI
    assert rc == 0
    # the demo kept its recording and the viewer data came from a finished session
    assert (tmp_path / "session" / "samples.csv").stat().st_size > 0
