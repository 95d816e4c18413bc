"""Independent numpy/scipy reference implementations used only by the tests."""
