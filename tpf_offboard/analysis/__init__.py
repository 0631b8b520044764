"""Layer 5: offline analysis: closed-loop simulation, Monte Carlo, figures."""
