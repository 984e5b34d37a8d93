"""Human and synthetic feedback: pairs of segments, label files, aggregation over workers, active pair choice."""
