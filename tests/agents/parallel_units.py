"""Unit functions for the pool tests, in a module that imports nothing heavy: a spawned
worker imports it in a fraction of a second."""

import time


def square_after_a_pause(x: int) -> int:
    """Later units finish first, so completion order differs from unit order."""
    time.sleep(0.05 * (3 - x % 4))
    return x * x


def fails_on_three(x: int) -> int:
    if x == 3:
        raise ArithmeticError(f"unit {x} failed")
    return x


def weighted_sum(weights: dict[str, float], tasks: list[float]) -> dict[str, float]:
    return {"total": sum(weights["w"] * t for t in tasks)}
