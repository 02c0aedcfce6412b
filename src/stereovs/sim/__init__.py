"""Closed-loop simulation: scenarios, measurement chain, batched servo loop, outputs, figures."""
