"""The synthetic paired speech-animation corpus with known ground truth (`facts synth`).

Entry points: :func:`facts.synth.corpus.build_corpus` (the whole corpus, as `facts synth`
writes it) and :func:`facts.synth.espeak.speak` (one utterance: audio plus the phone timeline
of that audio). The parts, in the order data flows through them:

- :mod:`~facts.synth.sentences`: phonetic pangrams and other sentences;
- :mod:`~facts.synth.espeak` and :mod:`~facts.synth.espeak_host`: libespeak-ng speech;
- :mod:`~facts.synth.phonemap`: espeak IPA phones to inventory tokens (and visemes);
- :mod:`~facts.synth.styles`: emotions and actors;
- :mod:`~facts.synth.timewarp`: take time <-> canonical time, and the warp files;
- :mod:`~facts.synth.visemes_pose`, :mod:`~facts.synth.coarticulation`: articulation;
- :mod:`~facts.synth.motion`: blinks, gaze, brows, head;
- :mod:`~facts.synth.animate`: one take's ARKit-52 animation;
- :mod:`~facts.synth.corpus`: every sentence in every style, written to disk.
"""
