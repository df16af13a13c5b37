"""Cooperation between vehicles in the field: each vehicle's work order (its lanes of the
cooperative split) and the headland gate that keeps two vehicles out of one headland at once
(issue 11 §1.3). The split itself is `companion.planning.cooperative`."""
