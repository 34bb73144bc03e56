<?xml version="1.0"?>
<!-- Material preview in the style of Mitsuba's documentation: a ball (meshes/preview_ball.ply)
     on a lathe pedestal (meshes/preview_stand.ply) on a checkerboard ground, lit only by the HDR
     environment map textures/sky.exr (rotated so that the sun, 35 degrees up, is behind the
     camera on its right). Every asset is written by make_assets.py.

     Parameters (-D key=value, or keyword arguments of lightcuts.load_file):
       bsdf   the ball's BSDF, one of the ids below (default plastic)
       ground checker | plain (uniform grey) | black      stand  stand | black
       sampler independent | stratified | ... (Mitsuba's samplers)
       envmap sky (with the sun) | sky_soft (the same sky without the sun's disk)
       flip   true turns the ball's normals inwards (the camera sees its back faces: the
              twosided case)
     A black ground and stand leave nothing for the ball's light to bounce off: direct light
     and the delta chains through the ball are then the whole image (tests/test_material_scenes.py).
     Render every material:  for b in plastic roughplastic ...; do
       ./lc render scenes/matpreview.xml -o $b.exr -D bsdf=$b; done -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="4"/>
    <default name="integrator" value="lightcuts"/>
    <default name="bsdf" value="plastic"/>
    <default name="ground" value="checker"/>
    <default name="stand" value="stand"/>
    <default name="flip" value="false"/>
    <default name="sampler" value="independent"/>
    <default name="envmap" value="sky"/>

    <integrator type="$integrator"/>

    <sensor type="perspective">
        <float name="fov" value="32"/>
        <transform name="to_world">
            <lookat origin="0, 2.9, 7.4" target="0, 1.0, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="$sampler"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="envmap">
        <string name="filename" value="textures/$envmap.exr"/>
        <float name="scale" value="0.5"/>
        <transform name="to_world"><rotate y="1" angle="200"/></transform>
    </emitter>

    <!-- The ball's materials (select with bsdf=ID). -->
    <bsdf type="plastic" id="plastic">
        <rgb name="diffuse_reflectance" value="0.70, 0.10, 0.06"/>
        <float name="int_ior" value="1.49"/>
    </bsdf>
    <bsdf type="roughplastic" id="roughplastic">
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="0.1"/>
        <rgb name="diffuse_reflectance" value="0.08, 0.20, 0.65"/>
    </bsdf>
    <bsdf type="roughdielectric" id="roughdielectric">
        <string name="distribution" value="ggx"/>
        <float name="alpha" value="0.15"/>
        <string name="int_ior" value="bk7"/>
    </bsdf>
    <bsdf type="dielectric" id="dielectric">
        <string name="int_ior" value="bk7"/>
    </bsdf>
    <bsdf type="thindielectric" id="thindielectric">
        <string name="int_ior" value="bk7"/>
    </bsdf>
    <bsdf type="conductor" id="conductor">
        <string name="material" value="Ag"/>
    </bsdf>
    <bsdf type="principled" id="principled">
        <rgb name="base_color" value="0.80, 0.55, 0.15"/>
        <float name="metallic" value="0.4"/>
        <float name="roughness" value="0.35"/>
        <float name="specular" value="0.5"/>
        <float name="clearcoat" value="0.6"/>
        <float name="clearcoat_gloss" value="0.7"/>
        <float name="sheen" value="0.3"/>
    </bsdf>
    <bsdf type="bumpmap" id="bumpmap">
        <texture type="bitmap">
            <string name="filename" value="textures/tiles_height.exr"/>
            <boolean name="raw" value="true"/>
            <transform name="to_uv"><scale x="4" y="2"/></transform>
        </texture>
        <float name="scale" value="0.5"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.75, 0.45, 0.20"/></bsdf>
    </bsdf>
    <bsdf type="normalmap" id="normalmap">
        <texture type="bitmap" name="normalmap">
            <string name="filename" value="textures/dimples_normal.exr"/>
            <boolean name="raw" value="true"/>
            <transform name="to_uv"><scale x="4" y="2"/></transform>
        </texture>
        <bsdf type="roughplastic">
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.2"/>
            <rgb name="diffuse_reflectance" value="0.55, 0.55, 0.50"/>
        </bsdf>
    </bsdf>
    <!-- One-sided diffuse inside the mask: through its holes the ball's inner faces are back
         faces, black, and light passing the holes never reaches a lit surface. -->
    <bsdf type="mask" id="mask">
        <texture type="bitmap" name="opacity">
            <string name="filename" value="textures/mask_dots.exr"/>
            <boolean name="raw" value="true"/>
            <transform name="to_uv"><scale x="4" y="2"/></transform>
        </texture>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.25, 0.65, 0.30"/></bsdf>
    </bsdf>
    <bsdf type="blendbsdf" id="blendbsdf">
        <float name="weight" value="0.4"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.60, 0.25, 0.50"/></bsdf>
        <bsdf type="conductor"><string name="material" value="Cu"/></bsdf>
    </bsdf>
    <!-- blendbsdf's two children alone (tests: a blend is linear in its weight) -->
    <bsdf type="diffuse" id="blend_diffuse"><rgb name="reflectance" value="0.60, 0.25, 0.50"/></bsdf>
    <bsdf type="conductor" id="blend_mirror"><string name="material" value="Cu"/></bsdf>
    <bsdf type="twosided" id="twosided">
        <bsdf type="roughplastic">
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="0.3"/>
            <rgb name="diffuse_reflectance" value="0.65, 0.60, 0.10"/>
        </bsdf>
    </bsdf>
    <bsdf type="roughconductor" id="roughconductor">
        <string name="material" value="Al"/>
        <string name="distribution" value="ggx"/>
        <texture type="bitmap" name="alpha">
            <string name="filename" value="textures/roughness_stripes.exr"/>
            <boolean name="raw" value="true"/>
        </texture>
    </bsdf>

    <!-- Ground and pedestal: plain has no sub-pixel checks to alias near the horizon; black
         reflects nothing (the configurations of the tests). -->
    <bsdf type="diffuse" id="checker">
        <texture type="checkerboard" name="reflectance">
            <rgb name="color0" value="0.40, 0.40, 0.40"/>
            <rgb name="color1" value="0.20, 0.20, 0.20"/>
            <transform name="to_uv"><scale value="1000"/></transform>
        </texture>
    </bsdf>
    <bsdf type="diffuse" id="plain"><rgb name="reflectance" value="0.30, 0.30, 0.30"/></bsdf>
    <bsdf type="diffuse" id="stand"><rgb name="reflectance" value="0.30, 0.30, 0.32"/></bsdf>
    <bsdf type="diffuse" id="black"><rgb name="reflectance" value="0, 0, 0"/></bsdf>

    <shape type="ply">
        <string name="filename" value="meshes/preview_ball.ply"/>
        <boolean name="flip_normals" value="$flip"/>
        <ref id="$bsdf"/>
    </shape>
    <shape type="ply">
        <string name="filename" value="meshes/preview_stand.ply"/>
        <ref id="$stand"/>
    </shape>
    <shape type="rectangle">  <!-- ground, 1000 x 1000, checks of 0.5 -->
        <transform name="to_world"><scale value="500"/><rotate x="1" angle="-90"/></transform>
        <ref id="$ground"/>
    </shape>
</scene>
