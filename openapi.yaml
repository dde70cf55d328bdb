openapi: 3.1.0
info:
  title: lensfit
  version: 0.1.0
  summary: Thick spherical lenses fitted to translucent meshes, and their refractions rendered.
  description: |
    lensfit approximates a translucent triangle mesh as thick spherical lenses (Patow &
    Delrieux, "Shape Approximation for Low-Cost Refraction Models") and renders its
    refractions from environment maps.

    Every error is JSON `{"error": {"code": "…", "message": "…"}}`: 400 the request cannot
    be read, 413 it is larger than this server accepts, 415 the body's type is not one the
    route reads, 422 it is well formed but cannot be served (e.g. a flat or degenerate mesh),
    503 the server is shedding load or the work ran out of time (retry after `Retry-After`
    seconds), 500 a server bug (the detail is logged, not sent).

    Limits are set when the server starts (`lensfit serve --help`); the defaults are a
    32 MiB body, 2,000,000 triangles and vertices per mesh, 4096 × 4096 pixels and 10 s per
    render, and bounded queues of fits and renders.
  license:
    name: MIT OR Apache-2.0
    identifier: MIT OR Apache-2.0
servers:
  - url: http://127.0.0.1:8080
paths:
  /v1/lenses:
    post:
      operationId: fitLenses
      summary: Fit a mesh with thick spherical lenses.
      description: |
        The body is the mesh file itself; its `Content-Type` names the format
        (`application/octet-stream`, or no type at all, means: recognise it from the bytes).
        glTF must embed its buffers (GLB `BIN` chunk or `data:` URIs): no request can make the
        server read a file. Answers are cached by content: the same body with the same
        parameters is fitted once.
      parameters:
        - name: ior
          in: query
          description: Index of refraction of the glass; the mesh file's own (glTF `KHR_materials_ior`) when absent, else 1.5.
          schema:
            type: number
            exclusiveMinimum: 0
        - name: tolerance
          in: query
          description: |
            Split the mesh into lens domains, as few as keep each within this optical error
            (radians: how differently, for 95% of the light through it, a domain's lens bends
            the rays along its axis from the surfaces it stands for; default 0.01, about a
            texel of a 160-pixel cube-map face, when only `max_domains` is given). Without
            `tolerance` and `max_domains` the mesh is fitted with one lens.
          schema:
            type: number
            exclusiveMinimum: 0
        - name: max_domains
          in: query
          description: |
            Split the mesh into at most this many lens domains (default 256 when only
            `tolerance` is given); fewer than the mesh's connected parts is a 400. Domains
            still outside the tolerance are flagged `meets_budget: false`.
          schema:
            type: integer
            minimum: 1
            maximum: 1024
        - name: incident
          in: query
          description: |
            Direction the light travels, `x,y,z` (any non-zero length). The lens axis is oriented
            along it, and it picks the axis of round objects whose principal plane is not unique.
          schema:
            type: string
            pattern: '^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*,\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*,\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$'
          example: 0,0,1
        - name: output
          in: query
          description: |
            What to answer: `json` (the default), the fit JSON; `gltf`, the mesh as a GLB with
            its lenses written in, as `lensfit fit --write-gltf` writes it (every primitive with a
            transmissive material gets `KHR_materials_volume.thicknessFactor`, the fitted
            thickness in the mesh's own coordinates, and its lenses under `extras.lensfit`;
            `KHR_materials_ior` where the material had none and `ior` is given; an OBJ or PLY mesh
            becomes clear glass; nothing else of the file changes); `preview`, the lens domains
            drawn each in its own colour with its axis, as `lensfit fit --preview` draws them
            (without `tolerance` or `max_domains`, under the default budget).
          schema:
            type: string
            enum: [json, gltf, preview]
        - name: width
          in: query
          description: Width of the preview in pixels (`output=preview` only; default 768). Width × height above the server's `--max-pixels` is a 413.
          schema:
            type: integer
            minimum: 1
            maximum: 8192
        - name: height
          in: query
          description: Height of the preview in pixels (`output=preview` only; default 576).
          schema:
            type: integer
            minimum: 1
            maximum: 8192
      requestBody:
        required: true
        description: The mesh file.
        content:
          model/obj:
            schema:
              type: string
            example: |
              v 0 0 0
              v 1 0 0
              v 0 1 0
              f 1 2 3
          text/plain:
            schema:
              type: string
            description: OBJ text.
          model/gltf+json:
            schema:
              type: object
            description: glTF 2.0 JSON with `data:` URI buffers.
          application/json:
            schema:
              type: object
            description: glTF 2.0 JSON with `data:` URI buffers.
          model/gltf-binary:
            schema:
              type: string
              format: binary
          model/ply:
            schema:
              type: string
              format: binary
          application/ply:
            schema:
              type: string
              format: binary
          application/octet-stream:
            schema:
              type: string
              format: binary
            description: Any of the formats above, recognised from its bytes.
      responses:
        '200':
          description: The fitted lens domains.
          headers:
            x-lensfit-cache:
              description: '`hit` when the answer came from the cache (or a concurrent identical request), `miss` when computed for this request.'
              schema:
                type: string
                enum: [hit, miss]
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitResponse'
            model/gltf-binary:
              schema:
                type: string
                format: binary
              description: '`output=gltf`: the GLB.'
            image/png:
              schema:
                type: string
                format: binary
              description: '`output=preview`: the domain preview.'
        '400':
          $ref: '#/components/responses/BadRequest'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/Unprocessable'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/render:
    post:
      operationId: render
      summary: Render a scene to PNG.
      description: |
        The body is the scene JSON of `lensfit render`. Meshes are inline (`obj` text or
        `gltf_base64`), cube faces and equirect images base64; a file `path` anywhere in the
        scene is refused with 400 naming the field.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/Scene'
      responses:
        '200':
          description: The image, 8-bit sRGB.
          headers:
            x-lensfit-auto:
              description: 'Under `"refraction": "auto"` only: compact JSON of its budget (`budget_deg`, `default_budget`), the share of glass samples it traced exactly (`traced_share`), and per lens domain (the first 32; `domains_omitted` counts the rest) its `object`, `domain`, `model`, `sheets` (whether `exact-lens` goes through the mesh''s cap sheets) and estimated `p95_deg` (`null` where traced).'
              schema:
                type: string
          content:
            image/png:
              schema:
                type: string
                format: binary
        '400':
          $ref: '#/components/responses/BadRequest'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/Unprocessable'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /v1/trade:
    post:
      operationId: trade
      summary: Measure a scene's speed/accuracy trade (`lensfit trade`).
      description: |
        The body is the scene JSON of `/v1/render`. The scene is rendered under every
        refraction model, through cube maps of 50, 100, 200 and 400 texels a face and, for a
        glass mesh, under several lens-domain budgets; each configuration is timed and scored
        against one `ray-traced` reference (the README's `lensfit trade` section). Admitted,
        timed and shed as a render (the render queue, the render timeout, 503); the samples of
        all its renders together (`width × height × spp` over every configuration and run,
        and the reference) are held to one render's sample limit, and the pixels of the
        images it keeps (`width × height` over every configuration and the reference) to
        one render's pixel limit (413 naming the limit). Peak memory
        is not measured by the service (`peak_memory_bytes` is `null`).
      parameters:
        - name: runs
          in: query
          description: Timed runs of each configuration.
          schema:
            type: integer
            minimum: 1
            maximum: 3
            default: 1
        - name: reference_spp
          in: query
          description: Samples per pixel of the `ray-traced` reference.
          schema:
            type: integer
            minimum: 1
            maximum: 64
            default: 16
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/Scene'
      responses:
        '200':
          description: The report, its two charts base64 in it.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TradeReport'
        '400':
          $ref: '#/components/responses/BadRequest'
        '408':
          $ref: '#/components/responses/RequestTimeout'
        '413':
          $ref: '#/components/responses/TooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/Unprocessable'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /:
    get:
      operationId: page
      summary: The web page, for a person.
      description: |
        Drop a mesh (OBJ, PLY, glTF, GLB) on it to see its lens table, the domain preview, a
        render of a default scene around it with a model selector, and to download the GLB
        with the fitted thickness. It loads only `/page.js` and `/page.css` from this server.
      responses:
        '200':
          description: The page.
          content:
            text/html:
              schema:
                type: string
  /page.js:
    get:
      operationId: pageScript
      summary: The web page's script.
      responses:
        '200':
          description: A JavaScript module.
          content:
            text/javascript:
              schema:
                type: string
  /page.css:
    get:
      operationId: pageStyle
      summary: The web page's style sheet.
      responses:
        '200':
          description: CSS.
          content:
            text/css:
              schema:
                type: string
  /healthz:
    get:
      operationId: health
      summary: Liveness, load and cache counters.
      responses:
        '200':
          description: The server is up.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
  /openapi.yaml:
    get:
      operationId: openapi
      summary: This document.
      responses:
        '200':
          description: The OpenAPI 3.1 description of this service.
          content:
            application/yaml:
              schema:
                description: This document, as YAML.
                type: object
                required: [openapi, info, paths]
                properties:
                  openapi:
                    const: 3.1.0
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/Unavailable'
components:
  responses:
    BadRequest:
      description: The request cannot be read (syntax, a bad parameter or field, a file path in a scene).
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    RequestTimeout:
      description: The request body did not arrive within the server's body timeout (`--body-timeout-ms`).
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    TooLarge:
      description: The body, mesh, image or what the request would build (triangles of a tessellation, environment texels) is larger than this server accepts; the message names the limit.
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    UnsupportedMediaType:
      description: The body's Content-Type is not one this route reads.
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    Unprocessable:
      description: Well formed, but cannot be served (an empty, flat, degenerate or unfittable mesh).
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    Internal:
      description: A server bug; the detail is in the server's log.
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    Unavailable:
      description: The server is shedding load, shutting down, or the work ran out of time; retry later.
      headers:
        Retry-After:
          description: Seconds after which a retry may succeed.
          schema:
            type: integer
            minimum: 0
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
  schemas:
    Error:
      type: object
      additionalProperties: false
      required: [error]
      properties:
        error:
          type: object
          additionalProperties: false
          required: [code, message]
          properties:
            code:
              type: string
              enum:
                - bad_request
                - not_found
                - method_not_allowed
                - request_timeout
                - payload_too_large
                - uri_too_long
                - headers_too_large
                - unsupported_media_type
                - unprocessable
                - internal
                - unavailable
                - error
            message:
              type: string
    Health:
      type: object
      additionalProperties: false
      required: [status, version, fits_in_flight, fits_running, renders_in_flight,
                 renders_running, cache]
      properties:
        status:
          const: ok
        version:
          type: string
        fits_in_flight:
          description: Fits admitted now, running or queued.
          type: integer
          minimum: 0
        fits_running:
          description: Fits holding a running slot now.
          type: integer
          minimum: 0
        renders_in_flight:
          description: Renders admitted now, running or queued.
          type: integer
          minimum: 0
        renders_running:
          description: Renders holding a running slot now.
          type: integer
          minimum: 0
        cache:
          type: object
          additionalProperties: false
          required: [entries, bytes, hits, misses, waiting]
          properties:
            entries:
              type: integer
              minimum: 0
            bytes:
              type: integer
              minimum: 0
            hits:
              type: integer
              minimum: 0
            misses:
              type: integer
              minimum: 0
            waiting:
              description: Fits waiting now for the answer an identical fit in flight
                is computing (they share its one computation).
              type: integer
              minimum: 0
    TradeReport:
      description: The `lensfit trade` report (`report.json`); the README's `lensfit trade` section says what each field measures.
      type: object
      additionalProperties: false
      required: [scene, reference, runs, memory_measured, configurations, pareto_front, notes]
      properties:
        scene:
          type: object
          additionalProperties: false
          required: [width, height, spp, objects, glass_objects, glass_meshes, environment, map_resolution]
          properties:
            width: {type: integer, minimum: 1}
            height: {type: integer, minimum: 1}
            spp: {type: integer, minimum: 1}
            objects: {type: integer, minimum: 0}
            glass_objects: {type: integer, minimum: 0}
            glass_meshes: {type: integer, minimum: 0}
            environment:
              enum: [grid, cube, equirect, scene]
            map_resolution: {type: integer, minimum: 1}
        reference:
          type: object
          additionalProperties: false
          required: [model, spp, object_pixels, eroded_pixels, time_s]
          properties:
            model: {const: ray-traced}
            spp: {type: integer, minimum: 1}
            object_pixels: {type: integer, minimum: 1}
            eroded_pixels: {type: integer, minimum: 0}
            time_s: {type: number, minimum: 0}
        runs: {type: integer, minimum: 1}
        memory_measured: {type: boolean}
        configurations:
          type: array
          minItems: 1
          items:
            $ref: '#/components/schemas/TradeConfiguration'
        pareto_front:
          description: Labels of the configurations on the Pareto front, fastest first.
          type: array
          minItems: 1
          items: {type: string}
        notes:
          type: array
          items: {type: string}
        tradeoff_png:
          description: tradeoff.png (p95 error against median time, log axes), base64.
          type: string
          contentEncoding: base64
        sheet_png:
          description: sheet.png (images and error heat maps), base64.
          type: string
          contentEncoding: base64
    TradeConfiguration:
      type: object
      additionalProperties: false
      required: [label, model, map_texels, budget, lenses, time, peak_memory_bytes, error, pareto]
      properties:
        label: {type: string}
        model:
          enum: [none, kay-greenberg, single-interface, paraxial-lens, exact-lens, ray-traced, auto]
        map_texels:
          description: Texels a face of the cube map looked up; null for the scene's own map.
          type: [integer, "null"]
          minimum: 1
        budget:
          type: object
          additionalProperties: false
          required: [kind, max_domains]
          properties:
            kind:
              enum: [scene, per-solid, max-domains, default]
            max_domains:
              type: [integer, "null"]
              minimum: 1
        lenses:
          description: The lenses the frame refracts through over the glass objects (each cap sheet of a mesh under exact-lens).
          type: integer
          minimum: 0
        time:
          type: object
          additionalProperties: false
          required: [median_s, min_s, max_s, runs_s]
          properties:
            median_s: {type: number, minimum: 0}
            min_s: {type: number, minimum: 0}
            max_s: {type: number, minimum: 0}
            runs_s:
              type: array
              minItems: 1
              items: {type: number, minimum: 0}
        peak_memory_bytes:
          type: [integer, "null"]
          minimum: 0
        error:
          type: object
          additionalProperties: false
          required: [pixels, mean_deg, p50_deg, p95_deg, max_deg, psnr_db, ssim]
          properties:
            pixels: {type: integer, minimum: 1}
            mean_deg: {type: number, minimum: 0}
            p50_deg: {type: number, minimum: 0}
            p95_deg: {type: number, minimum: 0}
            max_deg: {type: number, minimum: 0, maximum: 180}
            psnr_db:
              description: null when the eroded region is empty or the images agree exactly on it.
              type: [number, "null"]
            ssim:
              type: [number, "null"]
        pareto: {type: boolean}
        auto:
          $ref: '#/components/schemas/AutoReport'
    AutoReport:
      description: 'What `"refraction": "auto"` chose per lens domain, and the share of the glass samples it traced exactly (in a trade: of the first run of `auto`).'
      type: object
      required: [budget_deg, default_budget, probes, domains]
      properties:
        budget_deg:
          description: The error budget, degrees (95th percentile of the exit-direction error).
          type: number
          exclusiveMinimum: 0
        default_budget:
          description: Whether the budget is the default, the angle one pixel subtends.
          type: boolean
        probes: {type: integer, minimum: 0}
        glass_samples: {type: integer, minimum: 0}
        traced_samples: {type: integer, minimum: 0}
        traced_share: {type: number, minimum: 0, maximum: 1}
        domains:
          type: array
          items:
            type: object
            required: [object, domain, model, probes, reflected_share, candidates]
            properties:
              object: {type: integer, minimum: 0}
              domain: {type: integer, minimum: 0}
              reflected_share:
                description: 'Under `"fresnel": true`, the share of its probes whose exact path reflects more than 1/255 of its light back inside the glass, which only a trace follows (0 without Fresnel).'
                type: number
                minimum: 0
                maximum: 1
              model:
                description: The model chosen, or `ray-traced` where none carries the domain within the budget for less than a trace.
                enum: [none, kay-greenberg, single-interface, paraxial-lens, exact-lens, ray-traced]
              probes: {type: integer, minimum: 0}
              estimate:
                $ref: '#/components/schemas/AutoEstimate'
              candidates:
                type: array
                items:
                  type: object
                  required: [model, p95_deg, mean_deg, traced_share, sheets]
                  properties:
                    model:
                      enum: [none, kay-greenberg, single-interface, paraxial-lens, exact-lens]
                    p95_deg: {type: number, minimum: 0}
                    mean_deg: {type: number, minimum: 0}
                    traced_share: {type: number, minimum: 0, maximum: 1}
                    sheets: {type: boolean}
    AutoEstimate:
      description: A model's error on the probe rays against the ground truth.
      type: object
      required: [p95_deg, mean_deg, traced_share, sheets]
      properties:
        sheets:
          description: '`exact-lens` through the mesh''s cap sheets (one lens domain per separate solid, leaving through the mesh''s own faces) rather than its one fitted lens.'
          type: boolean
        p95_deg: {type: number, minimum: 0}
        mean_deg: {type: number, minimum: 0}
        traced_share:
          description: The share of the probes the model cannot carry (TIR, a miss of the caps), traced exactly.
          type: number
          minimum: 0
          maximum: 1
    Vec3:
      type: array
      items:
        type: number
      minItems: 3
      maxItems: 3
    Rgb:
      type: array
      items:
        type: number
        minimum: 0
      minItems: 3
      maxItems: 3
    FitResponse:
      type: object
      additionalProperties: false
      required: [mesh, ior, domains, meets_budget, limited]
      properties:
        mesh:
          type: object
          additionalProperties: false
          required: [vertices, triangles, watertight, bounds, oriented, dropped_degenerate]
          properties:
            vertices:
              type: integer
              minimum: 0
            triangles:
              type: integer
              minimum: 0
            watertight:
              type: boolean
              description: Closed and edge-manifold.
            bounds:
              type: object
              additionalProperties: false
              required: [min, max]
              properties:
                min:
                  $ref: '#/components/schemas/Vec3'
                max:
                  $ref: '#/components/schemas/Vec3'
            oriented:
              type: boolean
              description: Watertight and consistently wound.
            dropped_degenerate:
              type: integer
              minimum: 0
              description: Zero-area triangles dropped by validation.
        ior:
          type: number
          description: The index of refraction given to every lens.
        domains:
          type: array
          items:
            $ref: '#/components/schemas/Domain'
        budget:
          type: object
          description: The error budget the mesh was split under; absent for a single fitted lens.
          additionalProperties: false
          required: [tolerance, geometric_tolerance, max_domains]
          properties:
            tolerance:
              type: number
              description: Optical tolerance, radians.
            geometric_tolerance:
              type: [number, "null"]
              description: Geometric tolerance, a fraction of the object's size; null for none.
            max_domains:
              type: integer
              minimum: 1
        meets_budget:
          type: boolean
          description: Every domain meets the budget (always true for a single fitted lens).
        limited:
          type: boolean
          description: "`max_domains` stopped the splitting while some domain was outside the budget."
        stopped_by:
          type: string
          enum: [budget, max_domains, resolution]
          description: "Why the splitting stopped: every domain meets the budget, `max_domains` was reached, or the domains outside the budget are too small to split (the mesh is too coarse or noisy for the tolerance). Absent for a single fitted lens."
        assignments:
          type: array
          description: For each triangle, the id of its domain (on request).
          items:
            type: integer
            minimum: 0
    Domain:
      type: object
      additionalProperties: false
      required: [id, triangles, lens, fit, axis_ambiguous, axis_from_incident, eigenvalues, kind,
                 meets_budget]
      properties:
        id:
          type: integer
          minimum: 0
        triangles:
          type: integer
          minimum: 0
        lens:
          $ref: '#/components/schemas/Lens'
        fit:
          type: object
          additionalProperties: false
          required: [rms, max, points, surface_triangles, rim_triangles, surfaces]
          properties:
            rms:
              type: number
              description: Area-weighted RMS distance of the surface points to their spheres.
            max:
              type: number
            points:
              type: array
              description: Points fitted on surface 1 and surface 2.
              items:
                type: integer
                minimum: 0
              minItems: 2
              maxItems: 2
            surface_triangles:
              type: array
              items:
                type: integer
                minimum: 0
              minItems: 2
              maxItems: 2
            rim_triangles:
              type: integer
              minimum: 0
            surfaces:
              type: array
              items:
                $ref: '#/components/schemas/Surface'
              minItems: 2
              maxItems: 2
        axis_ambiguous:
          type: boolean
          description: The axis was chosen by convention (a round object and no `incident` to resolve it).
        axis_from_incident:
          type: boolean
        eigenvalues:
          type: array
          description: Eigenvalues of the area covariance, ascending.
          items:
            type: number
          minItems: 3
          maxItems: 3
        kind:
          type: string
          enum: [lens, shell]
          description: "`lens` (two surfaces) or `shell` (one surface: an open sheet or one side of a thin shell, rho1 = rho2, thickness 0)."
        meets_budget:
          type: boolean
          description: The domain's errors are within the budget.
        error:
          type: object
          description: The domain's errors, measured on probe rays traced exactly through the mesh.
          additionalProperties: false
          required: [optical, optical_rms, optical_max, geometric, geometric_rms, geometric_max, rays, uncarried]
          properties:
            optical:
              type: number
              description: "The optical error the tolerance bounds: the exit-direction error that the probe rays crossing the domain stay within, all but 5% of them (and at least 2), radians."
            optical_rms:
              type: number
            optical_max:
              type: number
            geometric:
              type: number
              description: The geometric error, a fraction of the size.
            geometric_rms:
              type: number
            geometric_max:
              type: number
            rays:
              type: integer
              minimum: 0
              description: The probe rays crossing the domain that the optical errors are measured on.
            uncarried:
              type: number
              minimum: 0
              maximum: 1
              description: The share of those rays that the domain's caps cannot carry out of the glass (counted apart from the angles).
    Lens:
      type: object
      additionalProperties: false
      required: [center, axis, plane, rotation, rho1, rho2, thickness, aperture, vertex1, vertex2,
                 paraxial, focal_length, v1, v2, ior]
      properties:
        center:
          $ref: '#/components/schemas/Vec3'
        axis:
          $ref: '#/components/schemas/Vec3'
        plane:
          type: array
          description: The principal plane `[a, b, c, d]`, `ax + by + cz + d = 0`.
          items:
            type: number
          minItems: 4
          maxItems: 4
        rotation:
          type: array
          description: World → lens frame; rows are the lens axes in world coordinates.
          items:
            $ref: '#/components/schemas/Vec3'
          minItems: 3
          maxItems: 3
        rho1:
          type: number
          description: Curvature of surface 1 (met first), 1/R, R > 0 when the centre lies downstream.
        rho2:
          type: number
        thickness:
          type: number
        aperture:
          type: number
        vertex1:
          $ref: '#/components/schemas/Vec3'
        vertex2:
          $ref: '#/components/schemas/Vec3'
        paraxial:
          type: object
          additionalProperties: false
          required: [alpha, beta, gamma, delta]
          properties:
            alpha:
              type: number
            beta:
              type: number
            gamma:
              type: number
            delta:
              type: number
        focal_length:
          type: [number, 'null']
          description: Effective focal length; null for an afocal lens.
        v1:
          type: number
        v2:
          type: number
        ior:
          type: number
    Surface:
      type: object
      additionalProperties: false
      required: [rho, z0, rms, max, points, area, iterations]
      properties:
        rho:
          type: number
        z0:
          type: number
        rms:
          type: number
        max:
          type: number
        points:
          type: integer
          minimum: 0
        area:
          type: number
        iterations:
          type: integer
          minimum: 0
    Scene:
      type: object
      additionalProperties: false
      required: [camera]
      properties:
        camera:
          type: object
          additionalProperties: false
          required: [position, look_at, fov_y_deg, width, height]
          properties:
            position:
              $ref: '#/components/schemas/Vec3'
            look_at:
              $ref: '#/components/schemas/Vec3'
            up:
              $ref: '#/components/schemas/Vec3'
            fov_y_deg:
              type: number
              exclusiveMinimum: 0
              exclusiveMaximum: 180
            width:
              type: integer
              minimum: 1
              maximum: 4294967295
            height:
              type: integer
              minimum: 1
              maximum: 4294967295
        environment:
          $ref: '#/components/schemas/Environment'
        objects:
          type: array
          maxItems: 256
          items:
            $ref: '#/components/schemas/Object'
        refraction:
          type: string
          enum: [none, kay-greenberg, single-interface, paraxial-lens, exact-lens, ray-traced, auto]
          default: paraxial-lens
          description: The refraction model. `auto` chooses, per glass object and lens domain, the cheapest model whose error measured on probe rays against the ground truth stays within `max_error_deg`, and traces exactly the rays that model cannot carry and the domains no model carries (the response's `x-lensfit-auto` header says what it chose).
        max_error_deg:
          type: number
          exclusiveMinimum: 0
          maximum: 180
          description: '`auto`''s error budget: the 95th percentile of the exit-direction error, in degrees; the angle one pixel subtends at the centre of the film when absent. Other models ignore it.'
        fresnel:
          type: boolean
          default: false
          description: '`false`: always refract, reflect only under total internal reflection.'
        prefilter:
          type: boolean
          default: true
          description: Filter each environment look-up over its sample's footprint (the spread of the looked-up directions between neighbouring pixels, read from the map's mip levels), so that a minifying lens does not alias. `ray-traced` never filters (its samples are exact; `spp` averages them).
        spp:
          type: integer
          minimum: 1
          maximum: 256
          description: Samples per pixel (stratified, deterministic); `width × height × spp` is limited to 16 × the pixel limit (413 above).
        lights:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [direction]
            properties:
              direction:
                $ref: '#/components/schemas/Vec3'
              color:
                $ref: '#/components/schemas/Rgb'
        ambient:
          $ref: '#/components/schemas/Rgb'
        max_depth:
          type: integer
          minimum: 1
          maximum: 64
          description: Bound on the surface interactions of a `ray-traced` path.
    Environment:
      oneOf:
        - type: object
          additionalProperties: false
          required: [kind]
          properties:
            kind:
              const: grid
            resolution:
              type: integer
              minimum: 1
              maximum: 1024
        - type: object
          additionalProperties: false
          required: [kind, faces]
          properties:
            kind:
              const: cube
            faces:
              type: object
              additionalProperties: false
              description: Each face a base64 PNG, JPEG, Radiance HDR or OpenEXR image (optionally a `data:` URI), OpenGL order and orientation.
              required: [px, nx, py, ny, pz, nz]
              properties:
                px:
                  type: string
                nx:
                  type: string
                py:
                  type: string
                ny:
                  type: string
                pz:
                  type: string
                nz:
                  type: string
        - type: object
          additionalProperties: false
          required: [kind, image]
          properties:
            kind:
              const: equirect
            image:
              type: string
              description: A latitude–longitude image, base64.
        - type: object
          additionalProperties: false
          required: [kind]
          properties:
            kind:
              const: scene
            resolution:
              type: integer
              minimum: 1
              maximum: 1024
            background:
              $ref: '#/components/schemas/Environment'
    Object:
      type: object
      additionalProperties: false
      required: [shape]
      properties:
        shape:
          oneOf:
            - type: object
              additionalProperties: false
              required: [sphere]
              properties:
                sphere:
                  type: object
                  additionalProperties: false
                  required: [center, radius]
                  properties:
                    center:
                      $ref: '#/components/schemas/Vec3'
                    radius:
                      type: number
                      exclusiveMinimum: 0
            - type: object
              additionalProperties: false
              required: [lens]
              properties:
                lens:
                  type: object
                  additionalProperties: false
                  required: [rho1, rho2, thickness, aperture, center, axis]
                  properties:
                    rho1:
                      type: number
                    rho2:
                      type: number
                    thickness:
                      type: number
                      exclusiveMinimum: 0
                    aperture:
                      type: number
                      exclusiveMinimum: 0
                    center:
                      $ref: '#/components/schemas/Vec3'
                    axis:
                      $ref: '#/components/schemas/Vec3'
            - type: object
              additionalProperties: false
              required: [mesh]
              properties:
                mesh:
                  type: object
                  additionalProperties: false
                  description: Exactly one of `obj` and `gltf_base64` (`path` is refused over HTTP).
                  properties:
                    obj:
                      type: string
                      description: OBJ text.
                    gltf_base64:
                      type: string
                      description: A glTF (embedded buffers) or GLB file, base64.
                    path:
                      type: string
                      description: Refused over HTTP (400); the CLI reads it relative to the scene file.
                    scale:
                      type: number
                      exclusiveMinimum: 0
                    translate:
                      $ref: '#/components/schemas/Vec3'
                    normals:
                      type: string
                      enum: [smooth, faceted]
                    domains:
                      type: object
                      additionalProperties: false
                      description: Under paraxial-lens and exact-lens, split the mesh into lens domains under this budget (the `POST /v1/lenses` parameters of the same names and defaults) and refract through the lenses and shells each ray meets; one fitted lens when absent.
                      properties:
                        tolerance:
                          type: number
                          exclusiveMinimum: 0
                        geometric_tolerance:
                          type: number
                          exclusiveMinimum: 0
                        max_domains:
                          type: integer
                          minimum: 1
                          maximum: 256
        material:
          oneOf:
            - type: object
              additionalProperties: false
              required: [glass]
              properties:
                glass:
                  type: object
                  additionalProperties: false
                  properties:
                    ior:
                      type: number
                      exclusiveMinimum: 0
                    tint:
                      $ref: '#/components/schemas/Rgb'
                    diffuse:
                      type: number
                    color:
                      $ref: '#/components/schemas/Rgb'
                    specular:
                      type: number
                    shininess:
                      type: number
                    kay_greenberg:
                      type: object
                      additionalProperties: false
                      properties:
                        kmin:
                          type: number
                          minimum: 0
                          maximum: 1
                        kmax:
                          type: number
                          minimum: 0
                          maximum: 1
                        m:
                          type: number
                          exclusiveMinimum: 0
            - type: object
              additionalProperties: false
              required: [opaque]
              properties:
                opaque:
                  type: object
                  additionalProperties: false
                  required: [color]
                  properties:
                    color:
                      $ref: '#/components/schemas/Rgb'
                    specular:
                      type: number
                    shininess:
                      type: number
