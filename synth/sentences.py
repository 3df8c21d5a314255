"""The sentences the synthetic corpus speaks.

``PANGRAMS`` are phonetic pangrams: each sentence holds (nearly) every English phoneme, as in
the paper's capture set (seven pangrams per emotion per actor). ``SENTENCES`` are further
everyday sentences, written for this project, rich in bilabials, labiodentals and rounded
vowels so that lip closure, lip tuck and pucker are exercised often. Together they cover every
viseme of Amazon Polly's table (a test checks this through espeak-ng and the viseme map).

:func:`choose_sentences` ``(n, seed)`` gives ``n`` sentences: the pangrams first, then the other
sentences in a seeded order, then, if more are wanted, sentences composed from a small seeded
grammar (:func:`compose_sentence`), so any corpus length can be reached without repeating
content. Raises :class:`~facts.toolkit.errors.FactsError` for a negative count.
"""

from __future__ import annotations

import numpy as np

from facts.toolkit.errors import FactsError

PANGRAMS: tuple[str, ...] = (
    ("The beige hue on the waters of the loch impressed all, including the French queen, "
     "before she heard that symphony again, just as young Arthur wanted."),
    "With tenure, Suzie would have all the more leisure for yachting, but her publications are no good.",
    "Shaw, those twelve beige hooks are joined if I patch a young, gooey mouth.",
    "Are those shy Eurasian footwear, cowboy chaps, or jolly earthmoving headgear?",
    ("That quick beige fox jumped in the air over each thin dog; look out, I shout, "
     "for he has foiled you again, creating chaos."),
    "The measure of a good choir is how few voices you hear when the young thin boy sings.",
    "Joy thought the vision of a huge brown mouse was a pure treasure, though nobody else agreed.",
)

SENTENCES: tuple[str, ...] = (
    "Bob bought a map of Bombay for his mum.",
    "My baby brother plays the piano beautifully.",
    "Five vivid fever dreams visited Vera every February.",
    "Who moved my blue boots into the room?",
    "Please pass the butter and the bread before supper.",
    "Maybe the moon will appear above the palm trees.",
    "Phil found four fine violins in the village shop.",
    "The pool was full of cool blue water by noon.",
    "Paul paid a pound for a pot of plum jam.",
    "Very few of the new brooms have wooden handles.",
    "Mike opened the umbrella when the rain began.",
    "Put the empty boxes by the back door, please.",
    "We wove a woollen rope from the wool of four sheep.",
    "The boat floated slowly over the foamy ocean.",
    "Peter picked a bouquet of purple poppies.",
    "Michael thought the theory was worth a fortune.",
    "Jump over the puddle and then move forward.",
    "The big brown bear ambled past the empty farm.",
    "Olive found the food at the fair far too sweet.",
    "Bring me the map, the compass and a warm bowl of soup.",
    "Vivian owns a van, a bike and a very old boat.",
    "Few people knew who wrote the famous poem.",
    "Mabel made a warm apple pie for the whole family.",
    "Whose shoes are these, and why are they wet?",
    "A bumblebee buzzed above the blooming primroses.",
    "Even the smallest mouse can move a pebble.",
    "The photographer framed the view of the misty valley.",
    "Barbara brought a basket of blueberries to the picnic.",
    "Fetch the brass pump from the barn before five.",
    "Ruth booted up the computer at two o'clock.",
    "Many months have passed since my last visit.",
    "Wolves howl at the full moon in November.",
    "Sam put his map and a few coins into his pocket.",
    "The farmer moved the cows to the upper meadow.",
    "Thank you for the lovely flowers and the warm welcome.",
    "Bill and Molly played ping pong in the basement.",
    "The mayor promised a new bridge by the spring.",
    "Hope for the best but prepare for the worst.",
    "Emma wore a blue woollen jumper to the party.",
    "The chef fried the fish in fresh vegetable oil.",
    "Mother put the pumpkin soup on the stove.",
    "Beneath the bridge the river flowed over smooth pebbles.",
    "Oliver has a fondness for old movies and popcorn.",
    "Move the vase from the table before it falls.",
    "The puppy chewed my new pair of brown boots.",
    "Ben baked a batch of muffins for breakfast.",
    "Food prices rose sharply over the summer.",
    "Pamela opened the window to feel the breeze.",
    "We must remember to phone the plumber tomorrow.",
    "The wind blew the leaves from the top of the oak.",
    "Few of the boys would admit that they were afraid.",
    "The museum is open from nine until five on Fridays.",
    "Mum prefers marmalade on warm buttered toast.",
    "Vanessa bought a velvet dress with puffed sleeves.",
    "Bubbles floated up from the bottom of the pool.",
    "A flock of pigeons flew above the empty market.",
    "Would you prefer a blue or a purple balloon?",
    "Poor Bruce lost both of his woollen mittens.",
    "The baby fell asleep after a warm bath.",
    "My father often fished by the old pier.",
    "Maybe we could move the meeting to Monday morning.",
    "The goat munched the moss off the bumpy wall.",
    "Bright yellow flowers bloomed beside the path.",
    "Pour the milk before you put the bread in the oven.",
    "The ferry moves between the two busy ports.",
    "Boris went to the pub to watch the football.",
    "Please fold the map and put it back in the box.",
    "Mary visited the famous temple with her brother.",
    "The movie was far better than the book.",
    "Few fools would swim in the pool in February.",
    "He whistled a merry tune as he walked home.",
    "Pack my box with five dozen liquor jugs.",
    "The five boxing wizards jump quickly.",
    "Sphinx of black quartz, judge my vow.",
)

_SUBJECTS = (
    "the baker", "my mother", "a farmer", "the poet", "our neighbour", "the pilot", "a woman",
    "the plumber", "my brother", "the boy", "a musician", "the vet", "Paula", "Bob", "Fiona",
)
_VERBS = (
    "moved", "bought", "found", "painted", "borrowed", "pushed", "fixed", "wrapped", "brought",
    "dropped", "polished", "opened", "photographed", "weighed", "removed",
)
_OBJECTS = (
    "a blue umbrella", "the broom", "five maps", "a warm pie", "the heavy box", "a purple vase",
    "the wooden boat", "my new boots", "a bowl of soup", "the old piano", "a few bottles",
    "the fishing rope", "a bunch of flowers", "the map of Bombay", "some bubble wrap",
)
_PLACES = (
    "by the pool", "before noon", "in the morning", "at the museum", "beside the window",
    "after supper", "near the bridge", "on Monday", "up the path", "over the wall",
    "from the market", "for the party", "below the roof", "with great care", "without a word",
)


def compose_sentence(rng: np.random.Generator) -> str:
    """One sentence from the seeded grammar: subject, verb, object, adverbial."""
    parts = [_SUBJECTS[rng.integers(len(_SUBJECTS))], _VERBS[rng.integers(len(_VERBS))]]
    parts += [_OBJECTS[rng.integers(len(_OBJECTS))], _PLACES[rng.integers(len(_PLACES))]]
    text = " ".join(parts)
    return text[0].upper() + text[1:] + "."


def choose_sentences(n: int, seed: int = 0) -> list[str]:
    """``n`` distinct sentences: pangrams, then the others shuffled by ``seed``, then composed ones."""
    if n < 0:
        raise FactsError(f"the number of sentences must not be negative, got {n}")
    rng = np.random.default_rng([seed, 5])
    order = [SENTENCES[i] for i in rng.permutation(len(SENTENCES))]
    chosen = list(PANGRAMS) + order
    seen = set(chosen)
    while len(chosen) < n:
        s = compose_sentence(rng)
        if s not in seen:
            seen.add(s)
            chosen.append(s)
    return chosen[:n]
