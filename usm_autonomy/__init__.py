"""usm-autonomy: onboard autonomy for an underwater swimming manipulator (USM)."""

__version__ = "0.1.0"
__all__ = ["__version__"]
