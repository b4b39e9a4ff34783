"""Recording file formats, one module each (the way python-can's `can/io` is laid out).

`csv` reads and writes samples CSVs, `raw` decodes a session's raw.bin again, `session` names the
files of a session directory and reads and writes session.toml and events.jsonl, `toml` is the one
TOML writer, and `recorder` is the acquisition listener that writes a whole session directory.
Nothing is imported here, so `devices.io.toml` costs no pyarrow.
"""
