"""vop's end-to-end tests (tests/e2e) and the pytest plugin that keeps CI from passing by skipping."""
