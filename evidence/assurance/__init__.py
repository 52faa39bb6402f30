"""Assurance: the claims and objectives (trace), the gate policy, verdicts, defeaters,
the gate and the Markdown summary. Reads evidence; computes nothing about the model."""
