"""Adapters for pretrained networks (see README.md in this folder). Nothing
here is imported at add-on start-up; each adapter imports its heavy
dependencies only when it is built."""
