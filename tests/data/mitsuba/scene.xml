<?xml version="1.0" encoding="utf-8"?>
<!-- torchvec loader fixture: every supported element once. Also loaded by Mitsuba 3 itself in
     tests/test_load_mitsuba.py to compare geometry, camera, materials and lights. -->
<scene version="3.0.0">
    <default name="light_height" value="1.5"/>
    <default name="res" value="48"/>
    <default name="roughness" value="0.25"/>

    <integrator type="direct">
        <integer name="emitter_samples" value="4"/>
    </integrator>

    <sensor type="perspective" id="cam">
        <float name="fov" value="40"/>
        <string name="fov_axis" value="y"/>
        <float name="near_clip" value="0.05"/>
        <float name="far_clip" value="50"/>
        <transform name="to_world">
            <lookat origin="1.5, 2.5, 4" target="0, 0.2, 0" up="0, 1, 0"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="16"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="$res"/>
            <integer name="height" value="32"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <bsdf type="diffuse" id="grey">
        <rgb name="reflectance" value="0.4, 0.5, 0.6"/>
    </bsdf>

    <bsdf type="twosided" id="metal">
        <bsdf type="roughconductor">
            <string name="distribution" value="ggx"/>
            <float name="alpha" value="$roughness"/>
            <string name="material" value="none"/>
            <rgb name="specular_reflectance" value="0.9, 0.7, 0.3"/>
        </bsdf>
    </bsdf>

    <shape type="rectangle" id="ground">
        <transform name="to_world">
            <scale value="3"/>
            <rotate x="1" angle="-90"/>
        </transform>
        <ref id="grey"/>
    </shape>

    <shape type="cube" id="box">
        <transform name="to_world">
            <scale x="0.3" y="0.5" z="0.4"/>
            <rotate y="1" angle="30"/>
            <translate x="-0.8" y="0.6" z="0.2"/>
        </transform>
        <ref name="bsdf" id="metal"/>
    </shape>

    <shape type="obj" id="tetra">
        <string name="filename" value="tetra.obj"/>
        <boolean name="face_normals" value="true"/>
        <transform name="to_world">
            <matrix value="0.5 0 0 0.6  0 0.5 0 0.1  0 0 0.5 -0.3  0 0 0 1"/>
        </transform>
        <bsdf type="conductor">
            <rgb name="specular_reflectance" value="0.8"/>
        </bsdf>
    </shape>

    <shape type="ply" id="panel">
        <string name="filename" value="quad.ply"/>
        <boolean name="flip_normals" value="true"/>
        <transform name="to_world">
            <translate x="0.2" y="0.1" z="-1.2"/>
        </transform>
        <bsdf type="diffuse">
            <float name="reflectance" value="0.7"/>
        </bsdf>
    </shape>

    <shape type="rectangle" id="lamp">
        <transform name="to_world">
            <scale x="0.4" y="0.3"/>
            <rotate x="1" angle="90"/>
            <translate y="$light_height"/>
        </transform>
        <emitter type="area">
            <rgb name="radiance" value="8, 7, 6"/>
        </emitter>
    </shape>

    <emitter type="point" id="bulb">
        <point name="position" x="-1" y="2" z="1"/>
        <rgb name="intensity" value="3, 3, 2"/>
    </emitter>
</scene>
