"""Schemathesis hooks for lensfit's CI: how to send the mesh media types the spec declares.

OBJ is text; glTF JSON is JSON; GLB and PLY are bytes.
"""

import schemathesis

schemathesis.serializer.alias("model/obj", "text/plain")
schemathesis.serializer.alias("model/gltf+json", "application/json")
schemathesis.serializer.alias("model/gltf-binary", "application/octet-stream")
schemathesis.serializer.alias("model/ply", "application/octet-stream")
schemathesis.serializer.alias("application/ply", "application/octet-stream")
