"""Shared by the sweep tests: a short real-model walk (2 steps) that every tiny test sweep uses as its base."""

WALK = """
kind = "walk"
schema = 1
name = "short"
model = "real"
[walk]
steps = 2
length = 0.02
[timing]
single = 0.4
double = 0.2
start = 0.4
end = 0.4
"""
