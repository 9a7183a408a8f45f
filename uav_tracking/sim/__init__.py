"""In-process engine: scenarios, the lockstep simulator, metrics, figures."""
