"""A user's env module that fails while it imports (``--env tests.broken_env_module:Any-v0``), with a
message of two lines: herkit must still print one."""

raise RuntimeError("boom at import\nsecond line of the message")
