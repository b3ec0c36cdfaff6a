"""Example controllers: ``python -m quadstep.examples.pd --instance I``."""
