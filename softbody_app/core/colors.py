"""Drawing colours a scene may name: what the renderer (pyvista) accepts, checked with the scene.

The core cannot import pyvista, so the names are listed here (pyvista's colour table and its
synonyms, lower case without the ``_``, ``-`` and space delimiters it ignores);
tests/test_scene_values.py checks the list against pyvista.
"""
from __future__ import annotations

import re

from .errors import SceneError

#: ``#rrggbb`` or ``#rrggbbaa`` (the ``#`` or ``0x`` prefix optional, as pyvista reads them)
_HEX = re.compile(r"(#|0x)?([0-9a-fA-F]{6}|[0-9a-fA-F]{8})")
COLOR_NAMES = frozenset((
    'aliceblue', 'alizarincrimson', 'antiquewhite', 'aqua', 'aquamarine', 'aureolineyellow',
    'azure', 'b', 'banana', 'beige', 'bisque', 'black', 'blanchedalmond', 'blue', 'blueviolet',
    'brick', 'brown', 'brownmadder', 'brownochre', 'burlywood', 'burntsienna', 'burntumber',
    'c', 'cadetblue', 'cadmiumlemon', 'cadmiumorange', 'cadmiumyellow', 'carrot', 'cerulean',
    'chartreuse', 'chocolate', 'chromeoxidegreen', 'cinnabargreen', 'cobalt', 'cobaltgreen',
    'coldgrey', 'coral', 'cornflowerblue', 'cornsilk', 'crimson', 'cyan', 'darkblue',
    'darkcyan', 'darkgoldenrod', 'darkgray', 'darkgreen', 'darkgrey', 'darkkhaki',
    'darkmagenta', 'darkolivegreen', 'darkorange', 'darkorchid', 'darkred', 'darksalmon',
    'darkseagreen', 'darkslateblue', 'darkslategray', 'darkslategrey', 'darkturquoise',
    'darkviolet', 'deepcadmiumred', 'deepcobaltviolet', 'deepnaplesyellow', 'deepochre',
    'deeppink', 'deepskyblue', 'dimgray', 'dimgrey', 'dodgerblue', 'eggshell', 'emeraldgreen',
    'englishred', 'firebrick', 'flesh', 'fleshochre', 'floralwhite', 'forestgreen', 'fuchsia',
    'g', 'gainsboro', 'geraniumlake', 'ghostwhite', 'gold', 'goldenrod', 'goldochre', 'gray',
    'green', 'greenishumber', 'greenyellow', 'grey', 'honeydew', 'hotpink', 'indianred',
    'indigo', 'ivory', 'ivoryblack', 'k', 'khaki', 'lampblack', 'lavender', 'lavenderblush',
    'lawngreen', 'lemonchiffon', 'lightblue', 'lightcadmiumred', 'lightcadmiumyellow',
    'lightcoral', 'lightcyan', 'lightgoldenrod', 'lightgoldenrodyellow', 'lightgray',
    'lightgreen', 'lightgrey', 'lightpink', 'lightsalmon', 'lightseagreen', 'lightskyblue',
    'lightslateblue', 'lightslategray', 'lightslategrey', 'lightsteelblue', 'lightviridian',
    'lightyellow', 'lime', 'limegreen', 'linen', 'm', 'madderlakedeep', 'magenta',
    'manganeseblue', 'maroon', 'marsorange', 'marsyellow', 'mediumaquamarine', 'mediumblue',
    'mediumorchid', 'mediumpurple', 'mediumseagreen', 'mediumslateblue', 'mediumspringgreen',
    'mediumturquoise', 'mediumvioletred', 'melon', 'midnightblue', 'mint', 'mintcream',
    'mistyrose', 'moccasin', 'navajowhite', 'navy', 'oldlace', 'olive', 'olivedrab', 'orange',
    'orangered', 'orchid', 'palegoldenrod', 'palegreen', 'paleturquoise', 'palevioletred',
    'papayawhip', 'paraview', 'paraviewbackground', 'paraviewbackgroundwarm', 'paraviewwarm',
    'peachpuff', 'peacock', 'permanentgreen', 'permanentredviolet', 'peru', 'pink', 'plum',
    'powderblue', 'purple', 'pv', 'r', 'raspberry', 'rawsienna', 'rawumber', 'rebeccapurple',
    'red', 'rosemadder', 'rosybrown', 'royalblue', 'saddlebrown', 'salmon', 'sandybrown',
    'sapgreen', 'seagreen', 'seashell', 'sepia', 'sienna', 'silver', 'skyblue', 'slateblue',
    'slategray', 'slategrey', 'snow', 'springgreen', 'steelblue', 'tab:blue', 'tab:brown',
    'tab:cyan', 'tab:gray', 'tab:green', 'tab:olive', 'tab:orange', 'tab:pink', 'tab:purple',
    'tab:red', 'tan', 'teal', 'terreverte', 'thistle', 'titaniumwhite', 'tomato', 'turquoise',
    'turquoiseblue', 'ultramarine', 'ultramarineviolet', 'vandykebrown', 'venetianred',
    'violet', 'violetred', 'w', 'warmgrey', 'wheat', 'white', 'whitesmoke', 'y', 'yellow',
    'yellowgreen', 'yellowochre', 'zincwhite',
))


def _formatted(name: str) -> str:
    return name.lower().replace("_", "").replace("-", "").replace(" ", "")


def check_color(path: str, value: str) -> str:
    """``value`` if it is a colour name or a hex colour the renderer takes, else ``SceneError``."""
    if _HEX.fullmatch(value) or _formatted(value) in COLOR_NAMES:
        return value
    raise SceneError(f"{path}: must be a colour name (such as red or steelblue) or a hex colour "
                     f"#rrggbb (got {value!r})")
