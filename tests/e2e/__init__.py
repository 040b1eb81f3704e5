"""End-to-end tests with the real consumers, run as modules by scripts/test
(``python -m tests.e2e.NAME``)."""


def check(condition, message=""):
    """An assertion that ``python -O`` does not strip: raises AssertionError with `message`."""
    if not condition:
        raise AssertionError(message)
