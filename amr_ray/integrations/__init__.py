"""Evolved AMR genomes in other RL libraries (optional extras; nothing else imports these)."""
