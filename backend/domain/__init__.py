"""Domain core: devices, controllers, design, analysis, protocols and the runner.

Nothing below this package imports FastAPI or SQLAlchemy (checked by tests/unit/test_layering.py).
"""
