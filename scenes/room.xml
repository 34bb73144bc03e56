<?xml version="1.0"?>
<!-- A room in the style of Mitsuba's documentation scenes: a tiled, bump-mapped floor
     (bumpmap of textures/tiles_height.exr over diffuse), a plastic teapot-like object
     (meshes/teapot.ply: lathe body, swept spout and handle -- not the Utah teapot), a solid
     glass bottle (dielectric, meshes/bottle.ply), a silver mirror on the left wall, lit by two
     area lights: a large one in the ceiling and a small warm one high on the right wall.
     The room spans x in [-3, 3], y in [0, 3], z in [-3, 3]; open behind the camera.
     Every asset is written by make_assets.py.
     Render at 512²:  ./lc render scenes/room.xml -o room.exr -D res=512 -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="4"/>
    <default name="integrator" value="lightcuts"/>
    <default name="sampler" value="independent"/>

    <integrator type="$integrator"/>

    <sensor type="perspective">
        <float name="fov" value="55"/>
        <transform name="to_world">
            <lookat origin="1.4, 1.8, 2.8" target="-0.6, 0.7, -1.1" up="0, 1, 0"/>
        </transform>
        <sampler type="$sampler"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="diffuse" id="wall"><rgb name="reflectance" value="0.70, 0.68, 0.62"/></bsdf>
    <bsdf type="diffuse" id="back_wall"><rgb name="reflectance" value="0.35, 0.45, 0.55"/></bsdf>
    <bsdf type="bumpmap" id="tiles">
        <texture type="bitmap">
            <string name="filename" value="textures/tiles_height.exr"/>
            <boolean name="raw" value="true"/>
            <transform name="to_uv"><scale value="3"/></transform>  <!-- 12 x 12 tiles of 0.5 -->
        </texture>
        <float name="scale" value="0.5"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.62, 0.52, 0.40"/></bsdf>
    </bsdf>

    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="-90"/></transform>
        <ref id="tiles"/>
    </shape>
    <shape type="rectangle">  <!-- ceiling -->
        <transform name="to_world"><scale value="3"/><rotate x="1" angle="90"/><translate y="3"/></transform>
        <ref id="wall"/>
    </shape>
    <shape type="rectangle">  <!-- back wall -->
        <transform name="to_world"><scale x="3" y="1.5"/><translate y="1.5" z="-3"/></transform>
        <ref id="back_wall"/>
    </shape>
    <shape type="rectangle">  <!-- left wall -->
        <transform name="to_world">
            <scale x="3" y="1.5"/><rotate y="1" angle="90"/><translate x="-3" y="1.5"/>
        </transform>
        <ref id="wall"/>
    </shape>
    <shape type="rectangle">  <!-- right wall -->
        <transform name="to_world">
            <scale x="3" y="1.5"/><rotate y="1" angle="-90"/><translate x="3" y="1.5"/>
        </transform>
        <ref id="wall"/>
    </shape>

    <shape type="rectangle" id="mirror">  <!-- 2.4 x 1.4, 1 cm off the left wall, facing +x -->
        <transform name="to_world">
            <scale x="1.2" y="0.7"/><rotate y="1" angle="90"/><translate x="-2.99" y="1.45" z="-1.0"/>
        </transform>
        <bsdf type="conductor"><string name="material" value="Ag"/></bsdf>
    </shape>
    <shape type="ply" id="teapot">
        <string name="filename" value="meshes/teapot.ply"/>
        <transform name="to_world"><scale value="0.8"/><rotate y="1" angle="-30"/><translate x="0.5" z="-0.9"/></transform>
        <bsdf type="plastic">
            <rgb name="diffuse_reflectance" value="0.08, 0.30, 0.55"/>
            <float name="int_ior" value="1.49"/>
        </bsdf>
    </shape>
    <shape type="ply" id="bottle">
        <string name="filename" value="meshes/bottle.ply"/>
        <transform name="to_world"><translate x="-1.0" z="-0.2"/></transform>
        <bsdf type="dielectric"><string name="int_ior" value="bk7"/></bsdf>
    </shape>

    <shape type="rectangle">  <!-- ceiling light, 1.2 x 0.8, facing down -->
        <transform name="to_world">
            <scale x="0.6" y="0.4"/><rotate x="1" angle="90"/><translate y="2.998" z="-0.6"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="22, 21, 19"/></emitter>
    </shape>
    <shape type="rectangle">  <!-- warm wall light, 0.5 x 0.3, on the right wall facing -x -->
        <transform name="to_world">
            <scale x="0.25" y="0.15"/><rotate y="1" angle="-90"/><translate x="2.998" y="2.3" z="-1.8"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0, 0, 0"/></bsdf>
        <emitter type="area"><rgb name="radiance" value="80, 48, 18"/></emitter>
    </shape>
</scene>
