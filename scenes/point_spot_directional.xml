<?xml version="1.0"?>
<!-- Objects on a ground plane lit by three delta lights, each of a different colour so that
     their shadows can be told apart: a warm point light at the left, a white spot light
     (cutoff 30 degrees, full intensity inside 20 degrees) from the right aimed at the blue
     cube, and a cool blue directional light from behind. No environment: the background is
     black, so the camera looks down onto the ground.
     Render at 512²:  ./lc render scenes/point_spot_directional.xml -o psd.exr -D res=512 -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="4"/>
    <default name="integrator" value="lightcuts"/>

    <integrator type="$integrator"/>

    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world">
            <lookat origin="0, 4.5, 7" target="0, 0.3, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <emitter type="point">
        <point name="position" x="-2.2" y="2.2" z="1.2"/>
        <rgb name="intensity" value="15, 10, 5"/>
    </emitter>
    <emitter type="spot">
        <transform name="to_world">
            <lookat origin="3, 4, 1.5" target="0.4, 0, -0.6"/>
        </transform>
        <float name="cutoff_angle" value="30"/>
        <float name="beam_width" value="20"/>
        <rgb name="intensity" value="22, 22, 20"/>
    </emitter>
    <emitter type="directional">
        <vector name="direction" x="0.35" y="-1" z="0.6"/>
        <rgb name="irradiance" value="0.6, 0.8, 1.3"/>
    </emitter>

    <shape type="rectangle">  <!-- ground, 200 x 200 -->
        <transform name="to_world"><scale value="100"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    </shape>
    <shape type="cube">  <!-- the spot light's target -->
        <transform name="to_world">
            <scale value="0.5"/><rotate y="1" angle="20"/><translate x="0.4" y="0.5" z="-0.6"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.35, 0.75"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="-1.3" y="0.6" z="0.3"/>
        <float name="radius" value="0.6"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.8, 0.8"/></bsdf>
    </shape>
    <shape type="sphere">
        <point name="center" x="1.5" y="0.4" z="1.2"/>
        <float name="radius" value="0.4"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.75, 0.25, 0.2"/></bsdf>
    </shape>
    <shape type="cube">  <!-- a post -->
        <transform name="to_world">
            <scale x="0.12" y="0.6" z="0.12"/><rotate y="1" angle="45"/><translate x="-0.2" y="0.6" z="1.6"/>
        </transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.65, 0.3"/></bsdf>
    </shape>
</scene>
