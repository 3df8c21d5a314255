"""The synthetic paired speech-animation corpus with known ground truth (`facts synth`)."""
