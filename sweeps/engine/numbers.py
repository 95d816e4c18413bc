"""Numbers typed by a user (options, CSV fields, axis specs): Python's `float` and `int`, without
its digit separators. Python reads "1_5" as 15; to a user it is a typo, so it is refused (a
ValueError, which every caller turns into its one-line error)."""


def user_float(text) -> float:
    """float(text), refusing "_" in a string."""
    if isinstance(text, str) and "_" in text:
        raise ValueError(f"{text!r} is not a number")
    return float(text)


def user_int(text) -> int:
    """int(text), refusing "_" in a string."""
    if isinstance(text, str) and "_" in text:
        raise ValueError(f"{text!r} is not an integer")
    return int(text)
