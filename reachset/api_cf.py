"""CF-1.10 metadata of every dataset the project writes (docs/data.md): the checker and helpers.

Rules (the CF conventions, as this project applies them): every data variable and every
coordinate has ``units`` (UDUNITS spelling; "1" for dimensionless quantities and labels) and
``long_name``; every label (an integer code) has ``flag_values`` and ``flag_meanings``; the
dataset has ``Conventions = "CF-1.10"``. No units string carries a second meaning (such as
"s (normalized: tau)"): normalized quantities are separate variables or attributes.
"""

import numpy as np

CONVENTIONS = "CF-1.10"


def attrs(long_name: str, units: str, **more) -> dict:
    """A variable's attributes: long_name, units and any more (e.g. comment)."""
    return {"long_name": long_name, "units": units, **more}


def flag_attrs(long_name: str, values, meanings: str, **more) -> dict:
    """A label's attributes: flag_values (int8) and the space-separated flag_meanings."""
    return {
        "long_name": long_name,
        "units": "1",
        "flag_values": np.asarray(values, np.int8),
        "flag_meanings": meanings,
        **more,
    }


def problems(ds) -> list[str]:
    """What keeps `ds` from the rules above (empty when it follows them)."""
    out = []
    if ds.attrs.get("Conventions") != CONVENTIONS:
        out.append(f"dataset: Conventions is {ds.attrs.get('Conventions')!r}, not {CONVENTIONS!r}")
    for name in list(ds.data_vars) + list(ds.coords):
        a = ds[name].attrs
        for key in ("units", "long_name"):
            if not isinstance(a.get(key), str) or not a.get(key):
                out.append(f"{name}: no {key}")
        if "description" in a:
            out.append(f"{name}: 'description' instead of long_name/comment")
        units = a.get("units")
        if isinstance(units, str) and "(" in units:
            out.append(f"{name}: units {units!r} carry a second meaning")
        if "flag_values" in a or "flag_meanings" in a:
            values = np.atleast_1d(a.get("flag_values", []))
            meanings = str(a.get("flag_meanings", "")).split()
            if len(values) != len(meanings):
                out.append(f"{name}: {len(values)} flag_values but {len(meanings)} flag_meanings")
        elif ds[name].dtype.kind in "iub" and name in ds.data_vars:
            out.append(f"{name}: an integer label without flag_values/flag_meanings")
    return out
