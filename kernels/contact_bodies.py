"""Contact device code of the body slots: what a slot's segment range makes of its outline.

A body is a range of segment rows (kernels/bodies.py `Segments`). A fragment of c segments of
a cylinder template of n segments of length l is, in its own frame, that cylinder shortened
to c l / n about its origin: its backstop half length is c l / (2 n), its capsule the
template's shortened by (n - c) l / (2 n) (a template capsule's end lies inside the fiber's
end by the lesser reach of the last ring of side markers and of the cap; a cut end's last
ring lies a ring's half pitch inside, no less, so the capsule holds the fragment). Its kind, radius,
template capsule radius and extent (a bound on its points' distance from its centre) are its
home body's. An empty slot has no outline: capsule radius -BIG, never near anything.
"""

import warp as wp

from warpfib.kernels.bodies import Cuts, Segments
from warpfib.kernels.contact import NO_SHAPE, Shapes
from warpfib.kernels.contact_points import BIG
from warpfib.kernels.contact_search import Search


@wp.struct
class Outlines:
    """Per body slot as built (a slot without markers: NO_SHAPE, template_radius -BIG): the
    capsule's half length, the template capsule radius, the extent and the backstop's kind,
    radius and half length."""

    capsule_half_length: wp.array(dtype=float)
    template_radius: wp.array(dtype=float)
    extent: wp.array(dtype=float)
    kind: wp.array(dtype=wp.int32)
    radius: wp.array(dtype=float)
    half_length: wp.array(dtype=float)


@wp.func
def outline_slot(
    b: int,
    least_radius: float,
    segments: Segments,
    built: Outlines,
    margin: wp.array(dtype=float),
    shapes: Shapes,
    capsule_half_length: wp.array(dtype=float),
    extent: wp.array(dtype=float),
):
    """Slot b's outline from its segment range; its capsule radius at least least_radius (the
    bent one a bending model wrote, which it rewrites for every held slot)."""
    c = segments.count[b]
    if c == 0:
        shapes.kind[b] = NO_SHAPE
        shapes.radius[b] = 0.0
        shapes.half_length[b] = 0.0
        shapes.template_radius[b] = -BIG
        shapes.capsule_radius[b] = -BIG
        capsule_half_length[b] = 0.0
        extent[b] = 0.0
        return
    home = segments.home[segments.first[b]]
    shapes.fiber[b] = home
    n = segments.template_count[home]
    half = built.half_length[home]
    kept = float(c) / float(n)  # exactly 1 for a whole fiber: its outline is the one built
    capsule_half_length[b] = built.capsule_half_length[home] - (1.0 - kept) * half
    shapes.half_length[b] = kept * half
    shapes.kind[b] = built.kind[home]
    shapes.radius[b] = built.radius[home]
    shapes.template_radius[b] = built.template_radius[home]
    shapes.capsule_radius[b] = wp.max(least_radius, built.template_radius[home] + margin[b])
    extent[b] = built.extent[home]


@wp.kernel(enable_backward=False)
def follow_bodies(
    cuts: Cuts,
    segments: Segments,
    built: Outlines,
    margin: wp.array(dtype=float),
    shapes: Shapes,
    capsule_half_length: wp.array(dtype=float),
    extent: wp.array(dtype=float),
    search: Search,
):
    """One thread a slot: a slot cut (or every slot, cuts.every != 0) takes its outline, and its
    child that of its new range with the slot's capsule radius at least; then the next
    evaluation searches (the new bodies have no neighbours or partners yet)."""
    b = wp.tid()
    if cuts.every != 0:
        outline_slot(b, shapes.capsule_radius[b], segments, built, margin, shapes, capsule_half_length, extent)
    else:
        k = cuts.child[b]
        if k < 0:
            return
        parent = shapes.capsule_radius[b]
        outline_slot(b, parent, segments, built, margin, shapes, capsule_half_length, extent)
        outline_slot(k, parent, segments, built, margin, shapes, capsule_half_length, extent)
    search.steps[0] = -1


@wp.kernel(enable_backward=False)
def widen_capsules(
    template_radius: wp.array(dtype=float), margin: wp.array(dtype=float), radius: wp.array(dtype=float)
):
    """Capsule radius = template capsule radius + margin, one thread a slot (an empty one stays -BIG)."""
    b = wp.tid()
    radius[b] = template_radius[b] + margin[b]
