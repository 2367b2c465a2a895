"""Fast float64 numpy queries of latent and modulated skills: the eager torch query's arithmetic
in one pass, derivatives in closed form (``latent``: x ↦ (ẋ, u); ``safety``: S and ∇S)."""
