"""softbody_app: a soft-body (mass-spring jelly cube) physics engine and desktop app."""
__version__ = "0.1.0"
