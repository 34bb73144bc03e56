"""A per-scene cache that a recycled address cannot fool.

Integrators build their lights (light sets, trees) once per scene. Keying that by ``id(scene)``
is wrong: once a scene is freed, the next one can be allocated at the same address (measured
here: within ~10 loads) and would be handed the old scene's lights. Mitsuba's ``Scene`` (a
nanobind object) does not support weak references or extra attributes, so the cache cannot
watch the scene itself. Instead :class:`SceneToken` holds strong references to the objects the
scene is made of (its emitters and shapes): while the token holds them they cannot be freed,
so no other scene can own the same objects, and a scene whose emitters and shapes are exactly
those objects, in the same order, is one whose lights and geometry are the cached ones. The
token does not hold the scene (an integrator loaded with the scene is referenced by it: that
would be a cycle through C++ that Python's collector cannot see), so a freed scene's emitters
and shapes live only as long as the cache entry — until the next render of another scene, or
:meth:`SceneCache.clear`.

A scene changed in place (``params.update()``) keeps its objects: call ``clear`` (the
integrators' ``invalidate``) after changing emitters or geometry.
"""
from __future__ import annotations

from typing import Any, Callable, Hashable


class SceneToken:
    """Identity of a scene by the objects it owns (module doc)."""

    __slots__ = ("_address", "_emitters", "_shapes")

    def __init__(self, scene):
        self._address = id(scene)
        self._emitters = tuple(scene.emitters())
        self._shapes = tuple(scene.shapes())

    def matches(self, scene) -> bool:
        if id(scene) != self._address:  # a cheap first test; alone it is not enough
            return False
        emitters, shapes = scene.emitters(), scene.shapes()
        return len(emitters) == len(self._emitters) and len(shapes) == len(self._shapes) \
            and all(a is b for a, b in zip(emitters, self._emitters)) \
            and all(a is b for a, b in zip(shapes, self._shapes))


class SceneCache:
    """One value per (scene, parameters): ``get(scene, params, build)`` returns the cached
    value when ``scene`` is the cached scene (:class:`SceneToken`) and ``params`` (any
    hashable/comparable value: the integrator's parameters the value depends on) are equal,
    otherwise ``build()``'s result, which it caches (one entry: the last scene)."""

    def __init__(self):
        self._token: SceneToken | None = None
        self._params: Hashable = None
        self._value: Any = None

    def lookup(self, scene, params: Hashable = None):
        """(hit, value): whether ``scene`` with ``params`` is cached, and the value."""
        hit = self._token is not None and self._params == params and self._token.matches(scene)
        return hit, (self._value if hit else None)

    def put(self, scene, params: Hashable, value: Any) -> Any:
        self._token, self._params, self._value = SceneToken(scene), params, value
        return value

    def get(self, scene, params: Hashable, build: Callable[[], Any]) -> Any:
        hit, value = self.lookup(scene, params)
        return value if hit else self.put(scene, params, build())

    def clear(self) -> None:
        """Forget the entry (and release the objects its token holds)."""
        self._token, self._params, self._value = None, None, None
