"""Request and response bodies of the REST API (pydantic), one module per resource.

Every request model forbids unknown fields and non-finite floats, so a typo or
a NaN is a 422 naming the field instead of a silently ignored or stored value.
Response models document the JSON the routes return (``/docs``, ``docs/api.md``).
"""
