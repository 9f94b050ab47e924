"""Constitutive laws as pure functions from UFL strain (and state) to UFL stress."""
