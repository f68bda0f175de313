"""Number formatting shared by the sections."""


def fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
