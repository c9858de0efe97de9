"""piezod: plans and drives a mobile piezorobot along a curve by the switching leg method."""

from __future__ import annotations

__version__ = "0.1.0"
