# Vocabulary of backend/semantics/lexicon.py: how captions of indoor objects are normalised,
# which names mean the same thing, which are broader names of others, and which things are
# parts (or contents) of which. Bump `version` whenever an answer of the lexicon changes: runs
# record it in their provenance.
version: 2

# Openings a captioner puts before the noun phrase; removed (longest first) before parsing.
lead_ins:
  - a photo of
  - a picture of
  - an image of
  - a close up of
  - a close-up of
  - a closeup of
  - a view of
  - a rendering of
  - a render of
  - a 3d rendering of
  - the image shows
  - the picture shows
  - the photo shows
  - this image shows
  - this is
  - there is
  - there are
  - it is
  - it's
  - this looks like
  - it looks like
  - the central object is
  - the object is

# Determiners and quantifiers dropped anywhere in the phrase.
articles: [a, an, the, some, this, that, these, those, one, two, three, several, many, few, various]

# Modifiers: words that describe a thing without changing what it is. A modifier is only
# removed when another word follows it ("orange mug" -> mug, but "orange" stays a fruit).
modifiers:
  colour: [red, green, blue, yellow, orange, purple, pink, brown, black, white, grey, gray, beige,
           silver, gold, golden, dark, light, bright, pale, cream, tan, navy, teal, maroon, turquoise,
           colorful, colourful, multicolored, multicoloured, striped, checkered, checked, patterned,
           speckled, spotted, transparent, clear]
  material: [wooden, wood, metal, metallic, steel, stainless, plastic, glass, ceramic, porcelain,
             leather, fabric, cloth, upholstered, cardboard, paper, marble, stone, concrete, chrome,
             aluminium, aluminum, iron, wicker, rattan, velvet, cotton, woolen, woollen, laminate]
  size: [small, large, big, little, tiny, huge, tall, short, long, wide, narrow, medium, mini,
         giant, compact, miniature, oversized, thin, thick, low, high]
  state: [open, opened, closed, empty, full, old, new, modern, vintage, antique, clean, dirty,
          broken, shiny, dusty, used, folded, stacked, round, square, rectangular, circular, flat,
          simple, plain, mounted, standing, hanging, sitting, partial, partially, visible, blurry,
          blurred, dim, single, double, cylindrical, curved, padded, soft, hard, heavy]

# Abstentions: answers that name nothing. A captioner that gives one (a detector that found
# nothing, a VLM that "cannot tell") has abstained: the answer never forms a consensus and never
# becomes a node's caption. `names` are whole answers after normalisation; `phrases` mark an
# answer as an abstention wherever they occur in it.
abstentions:
  names: [object, objects, thing, things, item, items, something, unknown, unknown object, nothing,
          none, n a, na, unclear, unidentified object, unidentifiable object, unrecognizable object,
          stuff, entity]
  phrases: [cannot tell, can't tell, cannot determine, can't determine, cannot identify, can't identify,
            not sure, unable to, i don't know, do not know, hard to tell, impossible to tell,
            not possible to, no object, not clear]

# Collective nouns: "a stack of books" names the books, not the stack.
collectives: [stack, pile, row, set, pair, group, bunch, collection, heap, couple, number, lot, bundle]

# Words that end a noun phrase: what follows describes another thing ("a mug on a desk").
phrase_breaks: [with, on, in, at, under, below, above, beside, behind, near, next, against,
                inside, onto, over, from, by, and, or, that, which, holding, containing, filled,
                sitting, standing, placed, lying, leaning, ',', ';']

# Plurals the suffix rules of lexicon.py get wrong.
irregular_plurals:
  shelves: shelf
  knives: knife
  leaves: leaf
  loaves: loaf
  people: person
  men: man
  women: woman
  children: child
  mice: mouse
  feet: foot
  teeth: tooth
  dishes: dish
  glasses: glass
  boxes: box
  couches: couch
  benches: bench
  watches: watch
  brushes: brush
  toothbrushes: toothbrush
  buses: bus

# Words the plural rules leave alone although they end in -s.
not_plural: [scissors, skis, glass, grass, bus, series, species, lens, news, chess, mattress, dress,
             canvas, gas, tennis, cactus, books, hair]

# Concepts. `name` is the canonical name (for the synthetic world: its category), `synonyms`
# are other names for exactly this thing, `is_a` lists broader names (hypernyms, themselves
# concepts). A name a caption may use for several different things ("table" for a desk, a
# coffee table, a side table or a dining table) is a concept of its own, broader than each of
# them, never forced onto one of them.
concepts:
  # Broader names.
  - {name: table, synonyms: [tables]}
  - {name: low table, is_a: [table]}
  - {name: seat, synonyms: [seating]}
  - {name: cabinet, synonyms: [cupboard, storage cabinet]}
  - {name: lamp, synonyms: [light, lighting, light fixture]}
  - {name: screen, synonyms: [display screen]}
  - {name: notebook}
  - {name: computer, synonyms: [pc]}
  - {name: pot}
  - {name: dish, synonyms: [dishware, tableware]}
  - {name: fruit, synonyms: [fruits, piece of fruit]}
  - {name: board}
  - {name: door}
  - {name: cup}
  - {name: oven}
  - {name: bag}
  - {name: cutlery, synonyms: [utensil, silverware, flatware]}
  - {name: furniture, synonyms: [piece of furniture]}
  - {name: appliance, synonyms: [kitchen appliance, home appliance]}
  - {name: container, synonyms: [box, storage box]}
  - {name: electronic device, synonyms: [device, electronics, gadget]}

  # The synthetic world's categories (shared/sim/catalog.py), canonical name = category.
  - {name: desk, synonyms: [office desk, work desk, writing desk, computer desk, study desk], is_a: [table, furniture]}
  - {name: office chair, synonyms: [desk chair, swivel chair, computer chair, task chair, rolling chair], is_a: [chair]}
  - {name: chair, synonyms: [dining chair, wooden chair, side chair, chairs], is_a: [seat, furniture]}
  - {name: stool, synonyms: [bar stool, kitchen stool, step stool], is_a: [seat, furniture]}
  - {name: bookcase, synonyms: [bookshelf, shelf, shelving unit, book shelf, bookshelves, shelving, shelves], is_a: [furniture]}
  - {name: books, synonyms: [row of books, stack of books, pile of books, set of books, book collection], is_a: [book]}
  - {name: book, synonyms: [hardcover, paperback, hardback, textbook], is_a: [notebook]}
  - {name: filing cabinet, synonyms: [file cabinet, drawer cabinet, filing drawer, file drawer cabinet], is_a: [cabinet, furniture]}
  - {name: drawer, synonyms: [desk drawer, cabinet drawer, drawers]}
  - {name: sofa, synonyms: [couch, settee, loveseat, love seat, sofa couch], is_a: [seat, furniture]}
  - {name: armchair, synonyms: [lounge chair, easy chair, arm chair, recliner, club chair], is_a: [chair]}
  - {name: coffee table, synonyms: [center table, centre table, cocktail table], is_a: [low table]}
  - {name: side table, synonyms: [end table, nightstand, night stand, bedside table, accent table], is_a: [low table]}
  - {name: dining table, synonyms: [kitchen table, dinner table], is_a: [table]}
  - {name: tv stand, synonyms: [tv cabinet, media console, tv table, tv unit, entertainment center, media cabinet, television stand], is_a: [cabinet, furniture]}
  - {name: television, synonyms: [tv, tv screen, television set, tv set, flat screen tv, flat-screen tv, telly], is_a: [screen, monitor, electronic device]}
  - {name: kitchen counter, synonyms: [counter, kitchen cabinet, base cabinet, countertop, counter top, kitchen cabinets, kitchen island], is_a: [cabinet]}
  - {name: cabinet door, synonyms: [cupboard door, kitchen cabinet door, cabinet doors], is_a: [door]}
  - {name: refrigerator, synonyms: [fridge, freezer, refrigerator freezer, fridge freezer], is_a: [appliance]}
  - {name: refrigerator door, synonyms: [fridge door, freezer door], is_a: [door]}
  - {name: handle, synonyms: [fridge handle, door handle, pull handle, drawer handle, cabinet handle, drawer pull]}
  - {name: trash can, synonyms: [bin, waste bin, garbage can, wastebasket, waste basket, trash bin, garbage bin, dustbin, rubbish bin, recycling bin], is_a: [container]}
  - {name: potted plant, synonyms: [plant, houseplant, house plant, pot plant, flower pot, flowerpot, indoor plant, plant pot, planter], is_a: []}
  - {name: vase, synonyms: [flower vase, jar], is_a: [pot, container]}
  - {name: floor lamp, synonyms: [standing lamp, floor light, standard lamp], is_a: [lamp]}
  - {name: desk lamp, synonyms: [table lamp, reading lamp, desk light, task lamp], is_a: [lamp]}
  - {name: monitor, synonyms: [computer monitor, display, computer screen, monitor screen, pc monitor], is_a: [screen, electronic device]}
  - {name: keyboard, synonyms: [computer keyboard, keypad], is_a: [electronic device]}
  - {name: computer mouse, synonyms: [mouse, wireless mouse], is_a: [electronic device]}
  - {name: laptop, synonyms: [notebook computer, laptop computer], is_a: [computer, notebook, electronic device]}
  - {name: mug, synonyms: [coffee mug, coffee cup, tea cup, teacup], is_a: [cup]}
  - {name: bottle, synonyms: [water bottle, plastic bottle, flask, drink bottle], is_a: [container]}
  - {name: bowl, synonyms: [fruit bowl, basket, salad bowl, mixing bowl], is_a: [dish, container]}
  - {name: apple, synonyms: [red apple, green apple], is_a: [fruit]}
  - {name: orange, synonyms: [tangerine, citrus, mandarin, citrus fruit], is_a: [fruit]}
  - {name: microwave, synonyms: [microwave oven], is_a: [oven, appliance]}
  - {name: kettle, synonyms: [electric kettle, teapot, water kettle, tea kettle], is_a: [appliance]}
  - {name: toaster, synonyms: [bread toaster, toaster oven], is_a: [appliance]}
  - {name: cooking pot, synonyms: [saucepan, pan, stockpot, stock pot, frying pan, cooking pan], is_a: [pot]}
  - {name: plate, synonyms: [dinner plate, saucer, plates], is_a: [dish]}
  - {name: cutting board, synonyms: [chopping board, bread board, breadboard], is_a: [board]}
  - {name: remote control, synonyms: [remote, tv remote, controller, remote controller], is_a: [electronic device]}
  - {name: picture frame, synonyms: [picture, painting, frame, poster, photo, photograph, artwork, wall art, framed picture, photo frame, art], is_a: []}
  - {name: whiteboard, synonyms: [white board, dry-erase board, dry erase board, marker board], is_a: [board]}
  - {name: printer, synonyms: [laser printer, copier, printing machine, photocopier, inkjet printer], is_a: [electronic device]}

  # The room itself (catalog STRUCTURAL): background.
  - {name: floor, synonyms: [ground, flooring, floor tiles, tiled floor, carpet floor]}
  - {name: wall, synonyms: [partition, walls, wall panel]}
  - {name: ceiling, synonyms: [roof, ceiling panel]}

  # Parts that are not categories of the synthetic world but that captions name.
  - {name: leg, synonyms: [chair leg, table leg, legs, furniture leg]}
  - {name: backrest, synonyms: [back rest, chair back, seat back]}
  - {name: armrest, synonyms: [arm rest, chair arm]}
  - {name: seat cushion, synonyms: [chair seat]}
  - {name: cushion, synonyms: [pillow, throw pillow, sofa cushion]}
  - {name: wheel, synonyms: [caster, castor, chair wheel]}
  - {name: tabletop, synonyms: [table top, desktop surface, desk top, desk surface, table surface]}
  - {name: knob, synonyms: [door knob, drawer knob]}
  - {name: lid, synonyms: [cover, cap]}
  - {name: spout}
  - {name: lampshade, synonyms: [lamp shade, shade]}
  - {name: light bulb, synonyms: [bulb]}
  - {name: leaf, synonyms: [foliage]}
  - {name: flower, synonyms: [flowers, blossom]}
  - {name: stand, synonyms: [base, monitor stand, monitor arm]}
  - {name: key, synonyms: [keys, keyboard key]}
  - {name: paper tray, synonyms: [printer tray, output tray]}
  - {name: cable, synonyms: [cord, wire, power cord]}

  # COCO classes (backend/perception/yolox.py) not covered above.
  - {name: person, synonyms: [man, woman, people, human, child, boy, girl]}
  - {name: bicycle, synonyms: [bike]}
  - {name: car, synonyms: [automobile]}
  - {name: motorcycle, synonyms: [motorbike]}
  - {name: airplane, synonyms: [aeroplane, plane, aircraft]}
  - {name: bus}
  - {name: train}
  - {name: truck, synonyms: [lorry]}
  - {name: boat, synonyms: [ship]}
  - {name: traffic light}
  - {name: fire hydrant, synonyms: [hydrant]}
  - {name: stop sign}
  - {name: parking meter}
  - {name: bench, is_a: [seat]}
  - {name: bird}
  - {name: cat}
  - {name: dog, synonyms: [puppy]}
  - {name: horse}
  - {name: sheep}
  - {name: cow}
  - {name: elephant}
  - {name: bear}
  - {name: zebra}
  - {name: giraffe}
  - {name: backpack, synonyms: [rucksack, school bag], is_a: [bag]}
  - {name: umbrella}
  - {name: handbag, synonyms: [purse], is_a: [bag]}
  - {name: tie, synonyms: [necktie]}
  - {name: suitcase, synonyms: [luggage], is_a: [bag]}
  - {name: frisbee}
  - {name: skis}
  - {name: snowboard}
  - {name: sports ball, synonyms: [ball, football, soccer ball, basketball]}
  - {name: kite}
  - {name: baseball bat}
  - {name: baseball glove}
  - {name: skateboard}
  - {name: surfboard}
  - {name: tennis racket, synonyms: [racket, racquet]}
  - {name: wine glass, synonyms: [glass, drinking glass]}
  - {name: fork, is_a: [cutlery]}
  - {name: knife, is_a: [cutlery]}
  - {name: spoon, is_a: [cutlery]}
  - {name: banana, is_a: [fruit]}
  - {name: sandwich}
  - {name: broccoli}
  - {name: carrot}
  - {name: hot dog}
  - {name: pizza}
  - {name: donut, synonyms: [doughnut]}
  - {name: cake}
  - {name: bed}
  - {name: toilet}
  - {name: cell phone, synonyms: [phone, mobile phone, smartphone, cellphone, mobile]}
  - {name: sink, synonyms: [kitchen sink, basin, wash basin]}
  - {name: clock, synonyms: [wall clock, alarm clock]}
  - {name: scissors}
  - {name: teddy bear, synonyms: [stuffed animal, plush toy, soft toy]}
  - {name: hair drier, synonyms: [hair dryer, hairdryer, blow dryer]}
  - {name: toothbrush}

# Part-whole: a part is a piece of its whole ("a handle is part of a refrigerator"). A whole
# listed here also covers the names broader and narrower than it (a leg is part of any chair).
parts:
  handle: [refrigerator, refrigerator door, cabinet door, drawer, kettle, cooking pot, mug, filing cabinet, microwave, toaster, trash can]
  drawer: [desk, filing cabinet, kitchen counter, tv stand, side table]
  cabinet door: [kitchen counter, tv stand]
  refrigerator door: [refrigerator]
  leg: [chair, stool, table, sofa, bed, bench, tv stand]
  backrest: [chair, sofa, bench]
  armrest: [chair, sofa]
  seat cushion: [chair, stool, sofa]
  cushion: [sofa, armchair]
  wheel: [office chair]
  tabletop: [table]
  knob: [cabinet door, drawer, kitchen counter, filing cabinet, microwave]
  lid: [kettle, cooking pot, trash can, bottle, toaster]
  spout: [kettle]
  lampshade: [lamp]
  light bulb: [lamp]
  leaf: [potted plant]
  flower: [potted plant]
  stand: [monitor, television, desk lamp, floor lamp]
  key: [keyboard]
  keyboard: [laptop]
  screen: [laptop]
  paper tray: [printer]
  cable: [monitor, television, desk lamp, floor lamp, laptop, printer, kettle, toaster, microwave]
  sink: [kitchen counter]

# Contents: things that fill a container and may hide it from a camera ("some books" seen
# in place of the bookcase they stand in). Not parts: the edge stage relates them by "in".
contents:
  books: [bookcase]
  book: [bookcase]
  fruit: [bowl]
  flower: [vase]
  plate: [kitchen counter]
