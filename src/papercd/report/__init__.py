"""Figures and the reproduction report (``papercd reproduce``)."""

__all__: list[str] = []
