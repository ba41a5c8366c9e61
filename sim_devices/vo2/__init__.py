"""Virtual subjects of thesis chapter 5: VO2 kinetics, breathing, the simulated gas analyser, presets."""
