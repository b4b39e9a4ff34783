"""Scripts that are not tests: `python tools/browser_screenshot.py` (the README screenshot) and
`python tools/measure_live.py` (the live app's Rerun cost). The browser test reuses the first."""
