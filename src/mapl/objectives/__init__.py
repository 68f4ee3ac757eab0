"""Objectives as data (the YAML files beside this module) and the prompt text a teacher is asked with."""
